"""Gabriel graph (paper section 2) and the graph shift operator, over true robot positions.

Tie convention: an edge {i, j} exists iff no other robot lies in the *closed* disc whose
diameter is the segment p_i p_j (a robot exactly on the circle, up to a relative tolerance of
1e-9, removes the edge). With this convention every Gabriel edge is an edge of every Delaunay
triangulation, so the O(N log N) Delaunay path equals the brute-force definition exactly, even
for co-circular points (a perfect square has no diagonals). Teams of up to ``DENSE_MAX_N``
robots skip Qhull and test every pair against every robot in a compiled loop (numba): the same
test, faster there.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.spatial import Delaunay, QhullError

_TIE_TOL = 1e-9  # relative tolerance of the on-circle test


def _check_positions(positions: np.ndarray) -> np.ndarray:
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"positions must have shape (N, 2), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("positions contain NaN or inf")
    return p


def _in_closed_disc(p: np.ndarray, i: np.ndarray, j: np.ndarray, k: np.ndarray) -> np.ndarray:
    """True where p_k lies in the closed disc with diameter p_i p_j (angle i-k-j >= 90 deg)."""
    a = p[i] - p[k]
    b = p[j] - p[k]
    scale = np.sum((p[i] - p[j]) ** 2, axis=-1)
    return np.sum(a * b, axis=-1) <= _TIE_TOL * scale


def gabriel_edges_bruteforce(positions: np.ndarray) -> np.ndarray:
    """Gabriel edges ``(E, 2)`` (i < j, sorted) by the definition, O(N^3). Reference for tests."""
    p = _check_positions(positions)
    n = len(p)
    edges = []
    for i in range(n):
        for j in range(i + 1, n):
            others = np.array([k for k in range(n) if k != i and k != j], dtype=int)
            if len(others) == 0 or not np.any(
                _in_closed_disc(p, np.full(len(others), i), np.full(len(others), j), others)
            ):
                edges.append((i, j))
    return np.array(edges, dtype=np.int64).reshape(-1, 2)


def _candidate_triangles(p: np.ndarray) -> np.ndarray | None:
    """Delaunay triangles ``(T, 3)``, or None when the points are degenerate (collinear)."""
    centred = p - p.mean(axis=0)
    extent = np.max(np.abs(centred)) + 1e-300
    if len(p) < 3 or np.linalg.svd(centred / extent, compute_uv=False)[-1] < 1e-10:
        return None
    try:
        return Delaunay(p).simplices
    except QhullError:
        return None


DENSE_MAX_N = 24  # up to here every pair is tested against every robot at once (faster)


def _distinct_positions(positions: np.ndarray) -> np.ndarray:
    p = _check_positions(positions)
    s = p[np.lexsort((p[:, 1], p[:, 0]))]  # equal rows end up next to each other
    if np.any(np.all(s[1:] == s[:-1], axis=1)):
        raise ValueError("two robots share the same position")
    return p


def gabriel_edges(positions: np.ndarray) -> np.ndarray:
    """Gabriel edges ``(E, 2)`` with i < j, lexicographically sorted.

    Teams of up to ``DENSE_MAX_N`` robots test every pair against every robot in a compiled loop
    (O(N^3), faster than Qhull there: ``make bench``'s Gabriel table); larger take
    the O(N log N) Delaunay path (:func:`gabriel_edges_delaunay`). Both apply the definition's
    test, so they give the same edges.
    """
    p = _distinct_positions(positions)
    return _dense_edges(p) if len(p) <= DENSE_MAX_N else _delaunay_edges(p)


def gabriel_edges_delaunay(positions: np.ndarray) -> np.ndarray:
    """Gabriel edges ``(E, 2)`` with i < j, lexicographically sorted; O(N log N) via Delaunay.

    A Delaunay edge is a Gabriel edge iff the vertices opposite it in its (one or two) adjacent
    triangles lie outside its closed diametral disc.
    """
    return _delaunay_edges(_distinct_positions(positions))


def _dense_edges(p: np.ndarray) -> np.ndarray:
    return _dense_edges_kernel(np.ascontiguousarray(p), _TIE_TOL)


@njit(cache=True)
def _dense_edges_kernel(p: np.ndarray, tol: float) -> np.ndarray:  # pragma: no cover (compiled)
    """Every pair i < j (lexicographic order) tested against every other robot k with the
    arithmetic of :func:`_in_closed_disc`, stopping at the first k that blocks it."""
    n = p.shape[0]
    out = np.empty((n * (n - 1) // 2, 2), dtype=np.int64)
    m = 0
    for i in range(n):
        for j in range(i + 1, n):
            dx = p[i, 0] - p[j, 0]
            dy = p[i, 1] - p[j, 1]
            limit = tol * (dx * dx + dy * dy)
            free = True
            for k in range(n):
                if k != i and k != j:
                    ax = p[i, 0] - p[k, 0]
                    ay = p[i, 1] - p[k, 1]
                    bx = p[j, 0] - p[k, 0]
                    by = p[j, 1] - p[k, 1]
                    if ax * bx + ay * by <= limit:
                        free = False
                        break
            if free:
                out[m, 0] = i
                out[m, 1] = j
                m += 1
    return out[:m]


def _delaunay_edges(p: np.ndarray) -> np.ndarray:
    n = len(p)
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    tri = _candidate_triangles(p)
    if tri is None:  # collinear: consecutive points along the line
        centred = p - p.mean(axis=0)
        direction = np.linalg.svd(centred)[2][0]
        order = np.argsort(centred @ direction, kind="stable")
        e = np.sort(np.stack([order[:-1], order[1:]], axis=1), axis=1)
        return e[np.lexsort((e[:, 1], e[:, 0]))]
    # every triangle contributes its three edges, each with its opposite vertex
    i = tri[:, [0, 1, 2]].ravel()
    j = tri[:, [1, 2, 0]].ravel()
    k = tri[:, [2, 0, 1]].ravel()
    blocked = _in_closed_disc(p, i, j, k)
    pairs = np.sort(np.stack([i, j], axis=1), axis=1)
    keys = pairs[:, 0] * n + pairs[:, 1]
    unique_keys, inverse = np.unique(keys, return_inverse=True)
    bad = np.zeros(len(unique_keys), dtype=bool)
    np.logical_or.at(bad, inverse, blocked)
    good = unique_keys[~bad]
    return np.stack([good // n, good % n], axis=1).astype(np.int64)


def graph_shift_operator(positions: np.ndarray) -> np.ndarray:
    """GSO ``S (N, N) float32``: symmetric 0/1 adjacency of the Gabriel graph, zero diagonal."""
    p = _check_positions(positions)
    s = np.zeros((len(p), len(p)), dtype=np.float32)
    e = gabriel_edges(p)
    s[e[:, 0], e[:, 1]] = 1.0
    s[e[:, 1], e[:, 0]] = 1.0
    return s


def edges_from_gso(gso: np.ndarray) -> np.ndarray:
    """Undirected edges ``(E, 2)`` (i < j) of a 0/1 adjacency matrix."""
    i, j = np.nonzero(np.triu(np.asarray(gso) > 0.5, k=1))
    return np.stack([i, j], axis=1).astype(np.int64)
