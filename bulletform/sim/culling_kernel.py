"""Ray geometry of exact culling, compiled with numba: which candidate rays meet which links.

Ray-shape intervals (the slab method for boxes, quadratics for cylinders and spheres) for one
ray at a time, and :func:`candidate_links`, one loop over (observer, target) pairs and the rays
of their ring x azimuth rectangle: robot box, then each link's box and outer shape, then the
inner shapes (:mod:`bulletform.sim.link_shapes`), in one pass without temporaries (a chain of
numpy passes over every candidate took 3x as long). :func:`intervals` and
:func:`inner_entries` apply the same code to arrays of rays (tests check them against dense
sampling). Shapes are coded as ``SHAPE_*`` rows (:func:`shape_table`). Metres, box frame.
"""

from __future__ import annotations

import numpy as np
from numba import njit

SHAPE_NONE, SHAPE_BOX, SHAPE_CYLINDER, SHAPE_SPHERE = 0, 1, 2, 3
_KINDS = {"box": SHAPE_BOX, "cylinder": SHAPE_CYLINDER, "sphere": SHAPE_SPHERE}
INF = np.inf


def shape_table(shapes, parts: int):
    """``kind (K,) int64, params (K, 7)`` for ``parts`` links from a tuple of
    :mod:`~bulletform.sim.link_shapes` shapes (None or missing: ``SHAPE_NONE``). Params: centre
    x, y, z, then box half sizes x, y, z; cylinder axis, radius, half length; sphere radius."""
    kind = np.zeros(parts, dtype=np.int64)
    params = np.zeros((parts, 7))
    for k, shape in enumerate((tuple(shapes or ()) + (None,) * parts)[:parts]):
        if shape is None:
            continue
        name, centre, q = shape
        kind[k] = _KINDS[name]
        params[k, :3] = centre
        if name == "box":
            params[k, 3:6] = q
        elif name == "cylinder":
            params[k, 3:6] = q[:3]  # axis, radius, half length
        else:
            params[k, 3] = q
    return kind, params


@njit(cache=True, inline="always")
def _inverse(d):
    return 1.0 / (1e-300 if d == 0.0 else d)


@njit(cache=True, inline="always")
def _slab(o, inv, lo, hi, t0, t1):
    """Where ``o + t d`` lies in ``lo..hi`` along one axis, intersected with ``[t0, t1]``."""
    a, b = (lo - o) * inv, (hi - o) * inv
    return max(t0, min(a, b)), min(t1, max(a, b))


@njit(cache=True, inline="always")
def _quadratic(a, b, c):
    """Roots interval of ``a t^2 + 2 b t + c <= 0`` (``a ~ 0``: all or nothing)."""
    if a < 1e-18:
        return (INF, -INF) if c > 0 else (-INF, INF)
    disc = b * b - a * c
    if disc < 0:
        return INF, -INF
    root = np.sqrt(disc)
    return (-b - root) / a, (-b + root) / a


@njit(cache=True)
def shape_interval(kind, table, k, o, d, inv, t0, t1):
    """``t_in, t_out`` of the ray ``o + t d`` (box frame, ``inv = 1 / d``) in shape ``kind``,
    row ``k`` of a :func:`shape_table` ``table``, clipped to ``[t0, t1]``."""
    if kind == SHAPE_BOX:
        for a in range(3):
            c, h = table[k, a], table[k, 3 + a]
            t0, t1 = _slab(o[a], inv[a], c - h, c + h, t0, t1)
        return t0, t1
    if kind == SHAPE_SPHERE:
        o0, o1, o2 = o[0] - table[k, 0], o[1] - table[k, 1], o[2] - table[k, 2]
        b = o0 * d[0] + o1 * d[1] + o2 * d[2]
        r = table[k, 3]
        lo, hi = _quadratic(1.0, b, o0**2 + o1**2 + o2**2 - r * r)
        return max(lo, t0), min(hi, t1)
    axis, radius, half = int(table[k, 3]), table[k, 4], table[k, 5]
    u, v = (1, 2) if axis == 0 else ((0, 2) if axis == 1 else (0, 1))
    ou, ov = o[u] - table[k, u], o[v] - table[k, v]
    lo, hi = _quadratic(
        d[u] * d[u] + d[v] * d[v], ou * d[u] + ov * d[v], ou * ou + ov * ov - radius * radius
    )
    c = table[k, axis]
    s_lo, s_hi = _slab(o[axis], inv[axis], c - half, c + half, -INF, INF)
    return max(max(lo, s_lo), t0), min(min(hi, s_hi), t1)


@njit(cache=True, inline="always")
def _inner_entry(kind, table, k, o, d, inv, t_min, t_max):
    """Where the ray enters the shape within ``[t_min, t_max]``; ``inf`` where it misses it or
    starts inside it (Bullet reports no hit on a shape a ray starts in)."""
    i0, i1 = shape_interval(kind, table, k, o, d, inv, -INF, t_max)
    return i0 if i0 < i1 and i0 > t_min else INF


@njit(cache=True)
def _each_ray(kind, table, origin, direction, t_min, t_max, entry_only):
    m = origin.shape[0]
    t_in, t_out = np.empty(m), np.empty(m)
    inv = np.empty(3)
    for r in range(m):
        for a in range(3):
            inv[a] = _inverse(direction[r, a])
        if entry_only:
            t_in[r] = _inner_entry(kind, table, 0, origin[r], direction[r], inv, t_min[r], t_max[r])
            t_out[r] = INF
        else:
            t_in[r], t_out[r] = shape_interval(
                kind, table, 0, origin[r], direction[r], inv, t_min[r], t_max[r]
            )
    return t_in, t_out


def _vector_args(shape, origin, direction, t_min, t_max):
    kind, table = shape_table((shape,), 1)
    o = np.ascontiguousarray(np.asarray(origin, dtype=float).T)
    d = np.ascontiguousarray(np.asarray(direction, dtype=float).T)
    m = len(o)
    t0 = np.ascontiguousarray(np.broadcast_to(np.asarray(t_min, dtype=float), (m,)))
    t1 = np.ascontiguousarray(np.broadcast_to(np.asarray(t_max, dtype=float), (m,)))
    return kind[0], table, o, d, t0, t1


def intervals(shape, origin, direction, t_min, t_max):
    """:func:`shape_interval` for many rays: ``t_in, t_out (M,)`` of ``origin + t direction``
    (``(3, M)``, unit directions) in a :mod:`~bulletform.sim.link_shapes` shape, clipped to
    ``[t_min, t_max]`` (scalars or ``(M,)``); a ray meets the shape iff ``t_in < t_out``."""
    return _each_ray(*_vector_args(shape, origin, direction, t_min, t_max), False)


def inner_entries(shape, origin, direction, t_min, t_max):
    """``(M,)``: where each ray enters the shape within ``[t_min, t_max]``, ``inf`` where it
    misses it or starts inside it (the ``sure_m`` of redundant-ray skipping)."""
    return _each_ray(*_vector_args(shape, origin, direction, t_min, t_max), True)[0]


@njit(cache=True)
def candidate_links(
    observer,
    target,
    ring_lo,
    n_rings,
    az_lo,
    n_az,
    rot,
    origin,
    dir_body,
    start,
    ground_end,
    n_azimuth,
    box_lo,
    box_hi,
    part_lo,
    part_hi,
    outer_kind,
    outer_q,
    inner_kind,
    inner_q,
    with_sure,
):
    """For every pair ``p`` (observer, target) and every ray of its rectangle, whether the ray
    meets the target: its robot box (``box_lo, box_hi (N, 3)``) before the ground, then, if
    ``part_lo, part_hi (N, K, 3)`` has K > 0 links, one of the links' boxes and outer shapes
    (``outer_kind SHAPE_BOX`` replaces the link's box). ``rot (P, 3, 3)`` turns the observer's
    body frame into the target's box frame, ``origin (P, 3)`` is the sensor there.

    Returns ``count`` and arrays (longer, first ``count`` valid) ``key`` (observer * R + ray),
    ``entry``, ``end`` (first link entry, last link exit) and ``sure`` (first entry into an inner
    shape from outside, ``inf`` if none or ``with_sure`` False); and ``n_stretch`` and
    ``stretch_of`` (index into those arrays), ``t_in``, ``t_out``: every link a ray meets.
    """
    rays_per_scan = dir_body.shape[0]
    parts = part_lo.shape[1]
    total = 0
    for p in range(len(observer)):
        total += n_rings[p] * n_az[p]
    key = np.empty(total, dtype=np.int64)
    entry = np.empty(total)
    end = np.empty(total)
    sure = np.empty(total)
    stretch_of = np.empty(total * max(parts, 1), dtype=np.int64)
    t_in_s = np.empty(total * max(parts, 1))
    t_out_s = np.empty(total * max(parts, 1))
    o = np.empty(3)
    d = np.empty(3)
    inv = np.empty(3)
    count = 0
    n_stretch = 0
    for p in range(len(observer)):
        j = target[p]
        for a in range(3):
            o[a] = origin[p, a]
        for dr in range(n_rings[p]):
            for da in range(n_az[p]):
                az = az_lo[p] + da
                if az >= n_azimuth:
                    az -= n_azimuth
                ray = (ring_lo[p] + dr) * n_azimuth + az
                for a in range(3):
                    d[a] = (
                        rot[p, a, 0] * dir_body[ray, 0]
                        + rot[p, a, 1] * dir_body[ray, 1]
                        + rot[p, a, 2] * dir_body[ray, 2]
                    )
                    inv[a] = _inverse(d[a])
                t_enter, t_exit = start[ray], ground_end[ray]
                for a in range(3):
                    t_enter, t_exit = _slab(
                        o[a], inv[a], box_lo[j, a], box_hi[j, a], t_enter, t_exit
                    )
                if not t_enter < t_exit:
                    continue
                first_stretch = n_stretch
                if parts == 0:
                    e_in, e_out, s = t_enter, t_exit, INF
                    stretch_of[n_stretch] = count
                    t_in_s[n_stretch] = t_enter
                    t_out_s[n_stretch] = t_exit
                    n_stretch += 1
                else:
                    t_start = start[ray]
                    e_in, e_out, s = INF, -INF, INF
                    for k in range(parts):
                        if outer_kind[k] == SHAPE_BOX:
                            t0, t1 = shape_interval(
                                SHAPE_BOX, outer_q, k, o, d, inv, t_start, t_exit
                            )
                        else:
                            t0, t1 = t_start, t_exit
                            for a in range(3):
                                t0, t1 = _slab(
                                    o[a], inv[a], part_lo[j, k, a], part_hi[j, k, a], t0, t1
                                )
                            if t0 < t1 and outer_kind[k] != SHAPE_NONE:
                                t0, t1 = shape_interval(
                                    outer_kind[k], outer_q, k, o, d, inv, t0, t1
                                )
                        if not t0 < t1:
                            continue
                        stretch_of[n_stretch] = count
                        t_in_s[n_stretch] = t0
                        t_out_s[n_stretch] = t1
                        n_stretch += 1
                        e_out = max(e_out, t1)
                        e_in = min(e_in, t0)
                        if with_sure and inner_kind[k] != SHAPE_NONE and t0 > t_start:
                            # a ray that starts in the link's outer shape may start in it: never sure
                            i0, i1 = shape_interval(
                                inner_kind[k], inner_q, k, o, d, inv, -INF, t_exit
                            )
                            if i0 < i1 and i0 > t_start:
                                s = min(s, i0)
                    if n_stretch == first_stretch:
                        continue
                key[count] = observer[p] * rays_per_scan + ray
                entry[count] = e_in
                end[count] = e_out
                sure[count] = s
                count += 1
    return count, key, entry, end, sure, n_stretch, stretch_of, t_in_s, t_out_s


@njit(cache=True)
def leave_links(end, segment, t_in, t_out):
    """In place: each ``end[s]`` inside a stretch ``t_in < end < t_out`` of its segment ``s``
    moves to that stretch's ``t_out``, again until it lies in none (overlapping links)."""
    moved = True
    while moved:
        moved = False
        for q in range(len(segment)):
            s = segment[q]
            if t_in[q] < end[s] < t_out[q]:
                end[s] = t_out[q]
                moved = True
