"""The P3-DX's collision shapes as Bullet ray-tests them, bracketed by an inner and an outer shape.

Every point where Bullet reports a ray hitting a link lies inside that link's *outer* shape, and
Bullet's surface encloses its *inner* shape. So a ray that meets no outer shape cannot hit the
robot, and a ray that enters an inner shape from outside surely hits it no later than that
entry. Dimensions come from ``data/urdf/p3dx.urdf`` and its meshes: Bullet's hits lie from 0.26 mm
inside the nominal chassis box to 2 mm outside the nominal hulls (mesh margins), and the wheel
and VLP-16 hulls are 32- and 24-gon prisms whose flat faces sit at ``r cos(pi / n)``; inner shapes
are shrunk by ``SHRINK_M`` below that and outer ones grown by ``GROW_M``. ``tests/test_lidar.py``
checks both properties on full scans of driven teams. The ray geometry on these shapes is
:mod:`bulletform.sim.culling_kernel`'s. Metres, in the base link's frame (the axle centre);
pybullet reports a base pose at the centre of mass, so :func:`in_com_frame` moves the shapes
there (a no-op for ``p3dx.urdf``, whose centre of mass is on the axle).
"""

from __future__ import annotations

import numpy as np

SHRINK_M = 0.001  # inner shapes: this far inside the nominal (inscribed) size
# outer shapes: this far beyond the nominal size (hits reach 1.0 mm beyond the box and the
# sphere, 2.0 mm beyond the hulls' circumscribed cylinders)
GROW_M = {"box": 0.0015, "sphere": 0.0015, "cylinder": 0.0025}

# nominal shapes: (kind, centre, params); a cylinder is (axis, radius, half length, polygon sides)
_NOMINAL = (
    ("box", (0.0, 0.0, 0.051), (0.455 / 2, 0.29 / 2, 0.177 / 2)),  # base_link (chassis)
    ("cylinder", (0.0, 0.1655, 0.0), (1, 0.0975, 0.037 / 2, 32)),  # left wheel, axis y
    ("cylinder", (0.0, -0.1655, 0.0), (1, 0.0975, 0.037 / 2, 32)),  # right wheel
    ("sphere", (-0.19, 0.0, -0.0575), 0.04),  # caster
    ("cylinder", (0.0, 0.0, 0.17535), (2, 0.0516, 0.0717 / 2, 24)),  # VLP-16, axis z
)


def _inner(shape):
    kind, centre, q = shape
    if kind == "box":
        return kind, centre, tuple(h - SHRINK_M for h in q)
    if kind == "sphere":
        return kind, centre, q - SHRINK_M
    axis, radius, half, sides = q
    return kind, centre, (axis, radius * np.cos(np.pi / sides) - SHRINK_M, half - SHRINK_M, sides)


def _outer(shape):
    kind, centre, q = shape
    if kind == "box":
        return kind, centre, tuple(h + GROW_M[kind] for h in q)
    if kind == "sphere":
        return kind, centre, q + GROW_M[kind]
    axis, radius, half, sides = q
    return kind, centre, (axis, radius + GROW_M[kind], half + GROW_M[kind], sides)


P3DX_INNER = tuple(_inner(s) for s in _NOMINAL)  # per link, in robot_link_bounds' order
P3DX_OUTER = tuple(_outer(s) for s in _NOMINAL)


def in_com_frame(shapes: tuple, com_m) -> tuple:
    """``shapes`` (per link, ``None`` allowed) moved from the base link frame to the frame of a
    base whose centre of mass lies at ``com_m (3,)`` m in that link frame."""
    return tuple(
        None
        if shape is None
        else (shape[0], tuple(float(c - o) for c, o in zip(shape[1], com_m, strict=True)), shape[2])
        for shape in shapes
    )
