"""Egocentric occupancy maps from LIDAR points (docs/design.md, "Environments").

Cell ``[i, j]`` covers body-frame ``x in [(i-50)*0.1, (i-49)*0.1)`` m (forward) and
``y in [(j-50)*0.1, (j-49)*0.1)`` m (left): 10 m x 10 m centred on the robot. Pure numpy.
"""

from __future__ import annotations

import functools

import numpy as np

MAP_SIZE = 100  # cells per side
RESOLUTION_M = 0.1  # cell edge length
# a map's axes: egocentric (paper), world-aligned (to_world_frame), egocentric + compass mark (add_compass)
MAP_FRAMES = ("body", "world", "compass")


def world_to_body(points_xy: np.ndarray, position: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Rotate/translate world points ``(..., M, 2)`` into the body frame of a robot at ``position`` (..., 2)."""
    d = np.asarray(points_xy, dtype=float) - np.asarray(position, dtype=float)[..., None, :]
    c = np.cos(heading)[..., None]
    s = np.sin(heading)[..., None]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def cell_indices(points_body: np.ndarray, size: int = MAP_SIZE, resolution: float = RESOLUTION_M):
    """Cell indices ``(i, j)`` of body-frame points ``(M, 2)`` and a mask of those inside the map."""
    idx = np.floor(np.asarray(points_body, dtype=float) / resolution).astype(np.int64) + size // 2
    inside = np.all((idx >= 0) & (idx < size), axis=-1)
    return idx[:, 0], idx[:, 1], inside


def occupancy_maps(
    points_body: np.ndarray,
    robot_index: np.ndarray,
    num_robots: int,
    size: int = MAP_SIZE,
    resolution: float = RESOLUTION_M,
) -> np.ndarray:
    """Rasterise body-frame points ``(M, 2)``, each owned by ``robot_index (M,)``, into ``uint8 (N, size, size)``."""
    maps = np.zeros((num_robots, size, size), dtype=np.uint8)
    if len(points_body):
        i, j, inside = cell_indices(points_body, size, resolution)
        maps[np.asarray(robot_index)[inside], i[inside], j[inside]] = 1
    return maps


def to_world_frame(
    maps: np.ndarray, headings: np.ndarray, resolution: float = RESOLUTION_M
) -> np.ndarray:
    """Turn each robot's egocentric map ``uint8 (N, S, S)`` to world-aligned axes (a compass).

    Each occupied cell's centre, a body-frame offset from the robot, is rotated by the robot's
    heading ``headings (N,)`` (rad) and binned again at the same resolution, so cell ``[i, j]``
    then covers world-axis offsets ``x in [(i-50)*0.1, (i-49)*0.1)`` m and likewise ``y``. Still
    centred on the robot; a cell binned twice may merge with a neighbour or leave a gap, and the
    corners of the body-frame square that turn outside the map are dropped.
    """
    maps = np.asarray(maps)
    size = maps.shape[-1]
    out = np.zeros_like(maps)
    n, i, j = np.nonzero(maps)
    if len(n):
        x = (i - size // 2 + 0.5) * resolution
        y = (j - size // 2 + 0.5) * resolution
        # body -> world axes is world_to_body's rotation by minus the heading, about the robot
        body = np.stack([x, y], axis=-1)[:, None, :]
        h = np.asarray(headings, dtype=float)[n]
        world = world_to_body(body, np.zeros((len(n), 2)), -h)[:, 0, :]
        wi, wj, inside = cell_indices(world, size, resolution)
        out[n[inside], wi[inside], wj[inside]] = 1
    return out


COMPASS_RING_CELLS = 2  # width of the map's border ring that carries the compass mark, cells
COMPASS_ARC_RAD = np.deg2rad(6.0)  # half-width of the mark, as a bearing from the map's centre


@functools.cache
def _ring(size: int, width: int):
    """Cells ``(i, j)`` of a map's outer ring ``width`` cells wide and their body-frame bearings
    (rad); cached (read-only arrays), as every ``env.step`` with a compass asks for the same ring."""
    i, j = np.mgrid[0:size, 0:size]
    edge = np.minimum(np.minimum(i, j), np.minimum(size - 1 - i, size - 1 - j))
    ri, rj = np.nonzero(edge < width)
    ring = (ri, rj, np.arctan2(rj - size / 2 + 0.5, ri - size / 2 + 0.5))
    for a in ring:
        a.setflags(write=False)
    return ring


def add_compass(
    maps: np.ndarray,
    headings: np.ndarray,
    width: int = COMPASS_RING_CELLS,
    arc: float = COMPASS_ARC_RAD,
) -> np.ndarray:
    """Egocentric maps ``uint8 (N, S, S)`` with a compass mark: the outer ring ``width`` cells wide
    is cleared, then its cells whose bearing from the map's centre lies within ``arc`` rad of world
    +x are set. World +x lies at body-frame bearing ``-heading`` (``headings (N,)``, rad), so the
    mark gives each robot its heading while the rest of the map stays egocentric. What LIDAR put in
    the ring (returns 4.8-5 m ahead or aside) is lost."""
    out = np.array(maps, dtype=np.uint8, copy=True)
    size = out.shape[-1]
    ri, rj, bearing = _ring(size, width)
    out[:, ri, rj] = 0
    east = -np.asarray(headings, dtype=float)[:, None]
    off = np.abs(np.angle(np.exp(1j * (bearing[None, :] - east))))
    n, k = np.nonzero(off <= arc)
    out[n, ri[k], rj[k]] = 1
    return out


def in_map(
    points_xy: np.ndarray, positions: np.ndarray, headings: np.ndarray, margin: float = 0.0
) -> np.ndarray:
    """``bool (N, M)``: world point ``m`` (``(M, 2)`` m) lies in the map square of robot ``n``
    (``positions (N, 2)`` m, ``headings (N,)`` rad), i.e. in one of its 100 x 100 cells; with
    ``margin`` (m), so does the point moved by up to ``margin`` along each of the robot's axes
    (it lies that far inside). Geometry only: whether its LIDAR would see a body there
    (occlusion, height) is not checked."""
    body = world_to_body(points_xy, np.asarray(positions, dtype=float), np.asarray(headings))
    n, m = body.shape[:2]
    shifts = (
        [(0.0, 0.0)]
        if margin == 0
        else [(dx, dy) for dx in (-margin, margin) for dy in (-margin, margin)]
    )
    inside = np.ones((n, m), dtype=bool)
    for shift in shifts:  # the square is convex and axis-aligned in the body frame: corners do
        inside &= cell_indices((body + np.asarray(shift)).reshape(-1, 2))[2].reshape(n, m)
    return inside


def blind_robots(
    positions: np.ndarray, headings: np.ndarray, landmark_mask, margin: float = 0.0
) -> np.ndarray:
    """``int (K,)``: the mobile robots (rows where not ``landmark_mask``) whose map square holds
    no other robot, mobile or landmark (:func:`in_map`): their maps are empty but for noise.
    With ``margin`` (m): those whose square holds no robot ``margin`` inside it (a superset)."""
    lm = np.asarray(landmark_mask, dtype=bool)
    pos = np.asarray(positions, dtype=float)
    mobile = np.flatnonzero(~lm)
    seen = in_map(pos, pos[mobile], np.asarray(headings)[mobile], margin)  # (mobile, every robot)
    seen[np.arange(len(mobile)), mobile] = False
    return mobile[~seen.any(axis=1)]


def landmarks_in_view(
    positions: np.ndarray, headings: np.ndarray, landmark_mask, margin: float = 0.0
) -> np.ndarray:
    """``bool (L,)``: each landmark (rows of ``positions`` where ``landmark_mask``) lies in the map
    square of at least one mobile robot (:func:`in_map`); with ``margin`` (m), that far inside."""
    lm = np.asarray(landmark_mask, dtype=bool)
    pos = np.asarray(positions, dtype=float)
    return np.asarray(in_map(pos[lm], pos[~lm], np.asarray(headings)[~lm], margin).any(axis=0))
