"""The P3-DX's collision shapes as Bullet ray-tests them, bracketed by an inner and an outer shape.

Every point where Bullet reports a ray hitting a link lies inside that link's *outer* shape, and
Bullet's surface encloses its *inner* shape. So a ray that meets no outer shape cannot hit the
robot, and a ray that enters an inner shape from outside surely hits it no later than that
entry. Dimensions come from ``data/urdf/p3dx.urdf`` and its meshes: Bullet's hits lie from 0.26 mm
inside the nominal chassis box to 2 mm outside the nominal hulls (mesh margins), and the wheel
and VLP-16 hulls are 32- and 24-gon prisms whose flat faces sit at ``r cos(pi / n)``; inner shapes
are shrunk by ``SHRINK_M`` below that and outer ones grown by ``GROW_M``. ``tests/test_lidar.py``
checks both properties on full scans of driven teams. Also the ray-slab geometry the LIDAR's
culling uses. Pure numpy; metres, base (COM) frame.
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


def inverse_direction(direction: np.ndarray) -> np.ndarray:
    """``1 / direction`` with 0 replaced by 1e300, so a ray parallel to a slab gets +-inf-like bounds
    (kept iff its origin lies between the slab's planes) instead of NaN."""
    d = np.where(direction == 0, 1e-300, direction)
    return 1.0 / d


def _axis_slab(origin, inv_d, lo, hi):
    """Interval of ``t`` with ``lo <= origin + t d <= hi`` along one axis, given ``inv_d = 1 / d``."""
    t1, t2 = (lo - origin) * inv_d, (hi - origin) * inv_d
    return np.minimum(t1, t2), np.maximum(t1, t2)


def slab_intersection(origin, inv_direction, lo, hi, t_min, t_max):
    """Ray-box intersection by the slab method: where ``origin + t * direction`` (box frame) lies in
    ``lo <= q <= hi`` (``(3,)``, or ``(3, M)`` one box per ray), clipped to ``[t_min, t_max]``.
    ``origin, inv_direction (3, M)``, axis first
    (contiguous rows are fast in numpy); ``inv_direction`` from :func:`inverse_direction` of unit
    directions, so ``t`` is in metres. Returns ``t_enter, t_exit (M,)``; a ray meets the box iff
    ``t_enter < t_exit``."""
    t_enter, t_exit = t_min, t_max
    for a in range(3):
        t1, t2 = _axis_slab(origin[a], inv_direction[a], lo[a], hi[a])
        t_enter, t_exit = np.maximum(t_enter, t1), np.minimum(t_exit, t2)
    return t_enter, t_exit


def box_interval(origin, inv_direction, centre, half, t_min, t_max):
    """:func:`slab_intersection` for the axis-aligned box ``centre +- half``."""
    c, h = np.asarray(centre), np.asarray(half)
    return slab_intersection(origin, inv_direction, c - h, c + h, t_min, t_max)


def _quadratic(a, b, c):
    """Roots interval of ``a t^2 + 2 b t + c <= 0`` for ``a >= 0`` (``a ~ 0``: all or nothing)."""
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        root = np.sqrt(np.maximum(disc, 0.0))
        lo, hi = (-b - root) / a, (-b + root) / a
    flat = a < 1e-18
    miss = np.where(flat, c > 0, disc < 0)
    lo = np.where(miss, np.inf, np.where(flat, -np.inf, lo))
    hi = np.where(miss, -np.inf, np.where(flat, np.inf, hi))
    return lo, hi


def cylinder_interval(origin, direction, inv_direction, centre, axis, radius, half, t_min, t_max):
    """Like :func:`box_interval` for the upright-in-``axis`` cylinder of ``radius`` and half
    length ``half`` around ``centre`` (``direction`` unit, ``(3, M)``)."""
    u, v = [a for a in range(3) if a != axis]
    ou, ov = origin[u] - centre[u], origin[v] - centre[v]
    du, dv = direction[u], direction[v]
    lo, hi = _quadratic(du * du + dv * dv, ou * du + ov * dv, ou * ou + ov * ov - radius * radius)
    c = centre[axis]
    s_lo, s_hi = _axis_slab(origin[axis], inv_direction[axis], c - half, c + half)
    return np.maximum(np.maximum(lo, s_lo), t_min), np.minimum(np.minimum(hi, s_hi), t_max)


def sphere_interval(origin, direction, centre, radius, t_min, t_max):
    """Like :func:`box_interval` for the ball of ``radius`` around ``centre`` (unit directions)."""
    o = [origin[a] - centre[a] for a in range(3)]
    b = o[0] * direction[0] + o[1] * direction[1] + o[2] * direction[2]
    lo, hi = _quadratic(np.ones_like(b), b, o[0] ** 2 + o[1] ** 2 + o[2] ** 2 - radius * radius)
    return np.maximum(lo, t_min), np.minimum(hi, t_max)


def shape_interval(shape, origin, direction, inv_direction, t_min, t_max):
    """:func:`box_interval`, :func:`cylinder_interval` or :func:`sphere_interval` of ``shape``
    (an entry of :data:`P3DX_INNER` or :data:`P3DX_OUTER`)."""
    kind, centre, q = shape
    if kind == "box":
        return box_interval(origin, inv_direction, centre, q, t_min, t_max)
    if kind == "sphere":
        return sphere_interval(origin, direction, centre, q, t_min, t_max)
    axis, radius, half, _ = q
    return cylinder_interval(
        origin, direction, inv_direction, centre, axis, radius, half, t_min, t_max
    )


def inner_entry(shape, origin, direction, inv_direction, t_min, t_max):
    """Entry ``(M,)`` m of rays into an inner shape within ``[t_min, t_max]``; ``inf`` where a ray
    misses it or starts inside it (Bullet reports no hit on a shape a ray starts in)."""
    t_in, t_out = shape_interval(shape, origin, direction, inv_direction, -np.inf, t_max)
    return np.where((t_in < t_out) & (t_in > t_min), t_in, np.inf)
