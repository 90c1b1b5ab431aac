"""Velodyne VLP-16 emulation with ``rayTestBatch`` and exact ray culling.

A scan has ``n_rings`` elevation rings x ``360 / azimuth_resolution`` azimuths, fixed to the robot
body. Rays start ``min_range_m`` (horizontally) from the sensor axis, outside the robot's own
footprint, so a robot never sees itself. Culling casts only the rays whose (azimuth, elevation)
can reach another robot's bounding cylinder; every other ray can only hit the ground (removed by
the height filter) or nothing, so the maps equal the full scan's. Noise and dropout are drawn
for every ray of the full scan, so culling does not change the random stream either.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np
import pybullet as p

from bulletform.constants import FOOTPRINT_RADIUS_M, LIDAR_HEIGHT_M, ROBOT_TOP_M
from bulletform.occupancy import MAP_SIZE, RESOLUTION_M, occupancy_maps

MAX_RAYS_PER_BATCH = 16383  # rayTestBatch loses/mangles results at 16384


@dataclass(frozen=True)
class LidarConfig:
    """VLP-16 parameters. Angles in degrees, lengths in metres."""

    n_rings: int = 16  # elevation channels
    elevation_min_deg: float = -15.0
    elevation_max_deg: float = 15.0
    azimuth_resolution_deg: float = 0.4  # VLP-16 at 20 Hz
    range_m: float = 10.0  # paper: 10 m sensing range
    noise_std_m: float = 0.03  # Gaussian range noise (datasheet accuracy)
    dropout: float = 0.0  # probability that a ray returns nothing
    height_m: float = LIDAR_HEIGHT_M  # optical centre above ground
    min_range_m: float = 0.30  # rays start this far out (horizontal), beyond the own footprint
    ground_filter_m: float = 0.05  # returns below this height are ground and removed
    culling: bool = True  # cast only rays that can hit another robot (exact)
    num_threads: int = 0  # rayTestBatch threads (0 = all cores)

    def __post_init__(self):
        if self.n_rings < 1 or self.azimuth_resolution_deg <= 0 or self.range_m <= self.min_range_m:
            raise ValueError(f"invalid LIDAR geometry: {self}")
        if self.noise_std_m < 0 or not 0 <= self.dropout < 1:
            raise ValueError(f"noise_std_m must be >= 0 and dropout in [0, 1): {self}")

    @classmethod
    def from_any(cls, value) -> LidarConfig:
        """Accept None, a LidarConfig or a dict of its fields (unknown keys raise TypeError)."""
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if isinstance(value, dict):
            unknown = set(value) - {f.name for f in fields(cls)}
            if unknown:
                raise TypeError(f"unknown LIDAR option(s): {sorted(unknown)}")
            return cls(**value)
        raise TypeError(f"lidar must be a LidarConfig or dict, got {type(value).__name__}")

    def to_dict(self) -> dict:
        return asdict(self)


class Lidar:
    """Scans all robots of a :class:`~bulletform.sim.world.World` at once and builds occupancy maps."""

    # conservative bounding cylinder of another robot
    body_radius_m = FOOTPRINT_RADIUS_M + 0.01
    body_top_m = ROBOT_TOP_M + 0.01

    def __init__(self, config: LidarConfig | None = None):
        self.config = c = config or LidarConfig()
        self.elevations = np.radians(
            np.linspace(c.elevation_min_deg, c.elevation_max_deg, c.n_rings)
        )
        self.n_azimuth = int(round(360.0 / c.azimuth_resolution_deg))
        self.azimuths = np.arange(self.n_azimuth) * np.radians(360.0 / self.n_azimuth)
        self.rays_per_scan = c.n_rings * self.n_azimuth
        # per ray (ring-major): elevation, body-frame azimuth, start and end distance along the ray
        el = np.repeat(self.elevations, self.n_azimuth)
        az = np.tile(self.azimuths, c.n_rings)
        self._dir_body = np.stack(
            [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1
        )
        self._az = az
        self._start = c.min_range_m / np.cos(el)
        self._end = np.full_like(el, c.range_m)

    # ---- which rays to cast -------------------------------------------------------------
    def candidate_rays(self, positions: np.ndarray, headings: np.ndarray) -> list[np.ndarray]:
        """For each robot, the ray indices that can hit another robot (all rays if culling is off)."""
        n = len(positions)
        if not self.config.culling:
            return [np.arange(self.rays_per_scan) for _ in range(n)]
        c = self.config
        res = 2 * np.pi / self.n_azimuth
        diff = positions[None, :, :] - positions[:, None, :]  # [i, j] = p_j - p_i
        dist = np.linalg.norm(diff, axis=-1)
        bearing = np.arctan2(diff[..., 1], diff[..., 0]) - headings[:, None]
        out = []
        rb, h0, top = self.body_radius_m, c.height_m, self.body_top_m
        for i in range(n):
            sel = []
            for j in range(n):
                if j == i or dist[i, j] - rb > c.range_m:
                    continue
                d = dist[i, j]
                near = max(d - rb, 1e-3)
                far = d + rb
                if d <= rb:
                    lo_az, hi_az = 0.0, 2 * np.pi - res
                    ring_mask = np.ones(c.n_rings, dtype=bool)
                else:
                    half = np.arcsin(rb / d)
                    lo_az, hi_az = bearing[i, j] - half, bearing[i, j] + half
                    tan_lo = (0.0 - h0) / near
                    tan_hi = (top - h0) / (near if top > h0 else far)
                    t = np.tan(self.elevations)
                    ring_mask = (t >= tan_lo - 1e-9) & (t <= tan_hi + 1e-9)
                rings = np.flatnonzero(ring_mask)
                if len(rings) == 0:
                    continue
                k = (
                    np.arange(int(np.floor(lo_az / res)), int(np.ceil(hi_az / res)) + 1)
                    % self.n_azimuth
                )
                sel.append((rings[:, None] * self.n_azimuth + k[None, :]).ravel())
            out.append(np.unique(np.concatenate(sel)) if sel else np.zeros(0, dtype=np.int64))
        return out

    # ---- casting ------------------------------------------------------------------------
    def _cast(
        self, client: int, starts: np.ndarray, ends: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """rayTestBatch in chunks of at most 16383 rays; returns hit body ids and hit fractions."""
        ids = np.empty(len(starts), dtype=np.int64)
        frac = np.empty(len(starts))
        for a in range(0, len(starts), MAX_RAYS_PER_BATCH):
            b = min(a + MAX_RAYS_PER_BATCH, len(starts))
            res = p.rayTestBatch(
                starts[a:b], ends[a:b], numThreads=self.config.num_threads, physicsClientId=client
            )
            ids[a:b] = [r[0] for r in res]
            frac[a:b] = [r[2] for r in res]
        return ids, frac

    def scan(
        self,
        client: int,
        positions: np.ndarray,
        headings: np.ndarray,
        rng: np.random.Generator,
        ground_id: int = 0,
    ):
        """Cast the scan of every robot. Returns body-frame hit points ``(M, 3)`` and their owner ``(M,)``.

        Ground returns and points below ``ground_filter_m`` are removed.
        """
        c = self.config
        n = len(positions)
        noise = (
            rng.standard_normal((n, self.rays_per_scan)) * c.noise_std_m
            if c.noise_std_m > 0
            else None
        )
        keep = rng.random((n, self.rays_per_scan)) >= c.dropout if c.dropout > 0 else None
        rays = self.candidate_rays(positions, headings)
        owner = np.concatenate([np.full(len(r), i) for i, r in enumerate(rays)]).astype(np.int64)
        ray = np.concatenate(rays).astype(np.int64)
        if len(ray) == 0:
            return np.zeros((0, 3)), owner
        cos, sin = np.cos(headings[owner]), np.sin(headings[owner])
        db = self._dir_body[ray]
        dirs = np.stack(
            [cos * db[:, 0] - sin * db[:, 1], sin * db[:, 0] + cos * db[:, 1], db[:, 2]], axis=1
        )
        origin = np.column_stack([positions[owner], np.full(len(ray), c.height_m)])
        s0, s1 = self._start[ray], self._end[ray]
        ids, frac = self._cast(client, origin + dirs * s0[:, None], origin + dirs * s1[:, None])
        hit = (ids >= 0) & (ids != ground_id)
        if keep is not None:
            hit &= keep[owner, ray]
        rng_m = s0 + frac * (s1 - s0)
        if noise is not None:
            rng_m = rng_m + noise[owner, ray]
        # body frame: rotate back by -heading -> just use the body-frame direction
        pts = db * rng_m[:, None]
        pts[:, 2] += c.height_m
        hit &= pts[:, 2] >= c.ground_filter_m
        return pts[hit], owner[hit]

    def occupancy_maps(self, client, positions, headings, rng, ground_id: int = 0) -> np.ndarray:
        """``uint8 (N, 100, 100)`` egocentric maps, each from that robot's own returns only."""
        pts, owner = self.scan(client, positions, headings, rng, ground_id)
        return occupancy_maps(pts[:, :2], owner, len(positions), MAP_SIZE, RESOLUTION_M)
