"""A modular perception → estimation → control baseline (``--controller modular``).

Each robot, from its own occupancy map only (no communication, no true positions): groups the
occupied cells into bodies (:func:`detect_robots`), estimates each body's centre, builds the
Gabriel graph of itself and what it detected, and applies the expert law (eq. 7, with a local
adaptive gain, and eq. 8) to those estimates. Pure numpy and scipy: testable without a simulator.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from bulletform.constants import D_STAR_M, MAX_WHEEL_SPEED_MPS
from bulletform.experts import GainSchedule, distance_gradient_law, to_wheel_action
from bulletform.graph import gabriel_edges
from bulletform.occupancy import MAP_SIZE, RESOLUTION_M

MERGE_RADIUS_M = 0.35
"""occupied cells whose centres lie within this distance of each other belong to one body
(single linkage): a P3-DX's returns come in pieces (chassis, wheels, sensor) up to about 0.5 m
across, while the bodies of two robots 2 m apart are more than 1.4 m apart"""
CENTRE_OFFSET_M = 0.12
"""a body's centre lies this far beyond the centroid of its visible cells, along the line of
sight: the LIDAR sees the near side only. Calibrated on clean scans of one P3-DX at 60 random
poses 0.8-4.5 m away (mean 0.120 m, SD 0.025 m; ``experiments/modular-calibration/run.py``).
The baseline's former fixed offset: ``ModularController(centre_offset_m=CENTRE_OFFSET_M)``,
``--controller modular-fixed`` in evaluation protocols"""
RANGE_OFFSETS = np.array(
    [
        (0.5, 0.071),
        (0.6, 0.082),
        (0.7, 0.119),
        (0.8, 0.122),
        (0.9, 0.118),
        (1.0, 0.120),
        (1.1, 0.120),
        (1.2, 0.122),
        (1.3, 0.115),
        (1.4, 0.122),
        (1.5, 0.122),
        (1.6, 0.124),
        (1.7, 0.115),
        (1.8, 0.105),
        (1.9, 0.075),
        (2.0, 0.082),
        (2.1, 0.123),
        (2.2, 0.123),
        (2.3, 0.138),
        (2.4, 0.136),
        (2.5, 0.140),
        (2.6, 0.137),
        (2.7, 0.139),
        (2.8, 0.131),
        (2.9, 0.133),
        (3.0, 0.137),
        (3.1, 0.132),
        (3.2, 0.137),
        (3.3, 0.138),
        (3.4, 0.146),
        (3.5, 0.132),
        (3.6, 0.136),
        (3.7, 0.130),
        (3.8, 0.132),
        (3.9, 0.139),
        (4.0, 0.133),
        (4.1, 0.136),
        (4.2, 0.134),
        (4.3, 0.138),
        (4.4, 0.144),
        (4.5, 0.123),
    ]
)
"""(centroid range m, offset m): the default, range-dependent offset, calibrated by
``experiments/modular-calibration/range_offset.py`` (2026-12-23; one P3-DX at 30 random poses
per 0.1 m of range, 0.6-4.6 m, the env's default 0.03 m range noise; each bin's mean, SD of a
pose 1.4-3.2 cm). Near 1.9-2.0 m, d* itself, a downward ring also lands on the robot's top and
pulls the centroid away from the near face: the offset there is 0.075-0.082 m, not 0.12"""


def range_offset(distance_m) -> np.ndarray:
    """The centre offset (m) for bodies whose cell centroid lies ``distance_m`` away: linear
    between :data:`RANGE_OFFSETS`' bins, their end values beyond them."""
    return np.interp(distance_m, RANGE_OFFSETS[:, 0], RANGE_OFFSETS[:, 1])


def cell_centres(cells_i: np.ndarray, cells_j: np.ndarray) -> np.ndarray:
    """Body-frame centres ``(M, 2)`` m of map cells ``[i, j]`` (cell [a, b] covers
    x ∈ [(a−50)/10, (a−49)/10) m, y likewise)."""
    return np.stack(
        [
            (cells_i - MAP_SIZE // 2 + 0.5) * RESOLUTION_M,
            (cells_j - MAP_SIZE // 2 + 0.5) * RESOLUTION_M,
        ],
        axis=1,
    )


def detect_robots(occupancy: np.ndarray, centre_offset_m: float | None = None) -> np.ndarray:
    """Estimated body-frame centres ``(K, 2)`` m of the robots in one map ``(100, 100)``: cells
    within ``MERGE_RADIUS_M`` of each other form one body, whose centre is its cells' centroid
    moved further along the line of sight by :func:`range_offset` of the centroid's range (or by
    a fixed ``centre_offset_m``). Robots closer than about 0.4 m merge into one; occluded ones
    are not seen."""
    m = np.asarray(occupancy) > 0
    if not m.any():
        return np.zeros((0, 2))
    ii, jj = np.nonzero(m)
    pts = cell_centres(ii, jj)
    pairs = cKDTree(pts).query_pairs(MERGE_RADIUS_M + 1e-9, output_type="ndarray")
    links = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), (len(pts), len(pts)))
    count, lab = connected_components(links, directed=False)
    centroid = np.zeros((count, 2))
    np.add.at(centroid, lab, pts)
    centroid /= np.bincount(lab, minlength=count)[:, None]
    dist = np.linalg.norm(centroid, axis=1, keepdims=True)
    offset = range_offset(dist) if centre_offset_m is None else centre_offset_m
    return centroid + offset * centroid / np.maximum(dist, 1e-9)


def local_graph(detected: np.ndarray, d_star: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The robot itself at the origin and ``detected (K, 2)`` (body frame): the points
    ``(K + 1, 2)``, the Gabriel edges at the robot (index 0) and its local error (mean
    |d − d*| / d* over those edges; 0 with none)."""
    pts = np.concatenate([np.zeros((1, 2)), np.asarray(detected, float).reshape(-1, 2)])
    if len(pts) < 2:
        return pts, np.zeros((0, 2), int), 0.0
    edges = gabriel_edges(pts)
    own = edges[(edges[:, 0] == 0) | (edges[:, 1] == 0)]
    if len(own) == 0:
        return pts, own, 0.0
    d = np.linalg.norm(pts[own[:, 0]] - pts[own[:, 1]], axis=1)
    return pts, own, float(np.mean(np.abs(d - d_star)) / d_star)


class ModularController:
    """Per robot: :func:`detect_robots` on its own map, then eq. (7) over its local Gabriel
    graph and eq. (8) with its own heading as 0 (it acts in its body frame). The adaptive gain
    (1 → 0.5 once the error is below 5 %, latched) runs on each robot's local error."""

    def __init__(
        self,
        d_star: float = D_STAR_M,
        max_wheel_speed: float = MAX_WHEEL_SPEED_MPS,
        centre_offset_m: float | None = None,
    ):
        self.d_star = d_star
        self.centre_offset_m = centre_offset_m  # None: the range-dependent offset
        self.max_wheel_speed = max_wheel_speed
        self.gains: list[GainSchedule] = []
        self.last_detections: list[np.ndarray] = []

    def reset(self) -> None:
        self.gains = []

    def act(self, obs: dict) -> np.ndarray:
        maps = np.asarray(obs["occupancy"])
        if len(self.gains) != len(maps):
            self.gains = [GainSchedule() for _ in maps]
        out = np.zeros((len(maps), 2), np.float32)
        self.last_detections = []
        for i, m in enumerate(maps):
            detected = detect_robots(m, self.centre_offset_m)
            self.last_detections.append(detected)
            pts, own, error = local_graph(detected, self.d_star)
            if len(own):
                k = self.gains[i](error)
                v = distance_gradient_law(pts, own, self.d_star, k)[:1]
                out[i] = to_wheel_action(v, np.zeros(1), self.max_wheel_speed)[0]
        return out

    __call__ = act
