"""Triangular-lattice targets for the triangulation teacher: a compact patch of N sites and its
fit to a team (rotation, translation, one site per robot). Pure numpy/scipy; metres, radians.

Why: in a perfect triangular lattice with spacing d* every Gabriel edge is a nearest-neighbour
pair at d* (the second neighbours, √3 d* and 2 d* apart, see a common neighbour at 120° and 180°),
so a team on a lattice patch has E_g = 0; a team driven to it cannot stall in the defects
(robots with five or seven neighbours) that hold the paper's eq. (7) (``docs/experiments.md``, "Why eq. (7) stalls").
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment


def lattice_patch(n: int, spacing: float) -> np.ndarray:
    """The ``n`` sites ``(n, 2)`` m of the triangular lattice of ``spacing`` m nearest to a site, centred.

    Sites are taken by distance from the origin site, ties broken by polar angle in [0, 2π) (so
    each shell fills counter-clockwise from +x); the patch is then shifted to its centroid.
    """
    if n < 1:
        raise ValueError(f"a lattice patch needs n >= 1 sites, got {n}")
    shells = int(np.ceil(np.sqrt(n))) + 2  # enough rings of sites to hold n of them
    grid_a, grid_b = np.meshgrid(np.arange(-shells, shells + 1), np.arange(-shells, shells + 1))
    a, b = grid_a.ravel(), grid_b.ravel()
    sites = np.stack([a + 0.5 * b, (np.sqrt(3) / 2) * b], axis=1)
    r2 = np.round(a * a + a * b + b * b)  # squared distance in units of spacing, an integer
    angle = np.mod(np.arctan2(sites[:, 1], sites[:, 0]), 2 * np.pi)
    order = np.lexsort((np.round(angle, 9), r2))[:n]
    patch = sites[order] * spacing
    return patch - patch.mean(axis=0)


def rotation(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def assign(positions: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Site index per robot ``(N,)`` minimising the sum of squared robot-to-site distances."""
    cost = np.sum((positions[:, None] - targets[None]) ** 2, axis=-1)
    _, cols = linear_sum_assignment(cost)
    return cols


def best_rotation(positions: np.ndarray, sites: np.ndarray) -> float:
    """Angle (rad) of the rotation about the origin that best maps ``sites`` onto ``positions``
    (both centred, row i onto row i) in least squares: the 2-D Kabsch solution."""
    cross = np.sum(sites[:, 0] * positions[:, 1] - sites[:, 1] * positions[:, 0])
    dot = np.sum(sites * positions)
    return float(np.arctan2(cross, dot))


def fit_patch(
    positions: np.ndarray,
    patch: np.ndarray,
    theta: float | None = None,
    search_angles: int = 24,
    refine: int = 3,
) -> tuple[np.ndarray, float]:
    """Targets ``(N, 2)`` m (robot i's site) and the angle (rad) of the patch fitted to ``positions``.

    The patch is centred on the team's centroid (the least-squares translation for any
    assignment) and turned by ``theta``; with ``theta`` None the start angle is the best of
    ``search_angles`` evenly spaced ones. Then ``refine`` rounds of: assign sites (least
    squares), re-fit the angle (Kabsch); a round is kept only if it lowers the cost.
    """
    p = np.asarray(positions, dtype=float)
    centre = p.mean(axis=0)
    q = p - centre

    def cost_of(angle):
        sites = patch @ rotation(angle).T
        cols = assign(q, sites)
        return float(np.sum((q - sites[cols]) ** 2)), cols

    if theta is None:
        angles = 2 * np.pi * np.arange(search_angles) / search_angles
        theta = min(angles, key=lambda ang: cost_of(ang)[0])
    cost, cols = cost_of(theta)
    for _ in range(refine):
        new_theta = best_rotation(q, patch[cols])
        new_cost, new_cols = cost_of(new_theta)
        if new_cost >= cost - 1e-12:
            break
        theta, cost, cols = new_theta, new_cost, new_cols
    return centre + (patch @ rotation(theta).T)[cols], float(theta)
