"""Velodyne VLP-16 emulation with ``rayTestBatch`` and exact ray culling.

A scan has ``n_rings`` elevation rings x ``360 / azimuth_resolution`` azimuths, fixed to the robot
body. Rays start ``min_range_m`` (horizontally) from the sensor axis, outside the robot's own
footprint, so a robot never sees itself. Culling is exact: it casts only the rays that pass
through the bounding box of one of another robot's links (chassis, wheels, caster, sensor)
before meeting the ground plane, each ending at its last box exit; every other ray, and every
ray beyond that point, can only hit the ground (removed by the height filter) or nothing, so
the maps equal the full scan's. Noise and dropout are drawn for every ray of the full scan, so
culling does not change the random stream either.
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


@dataclass(frozen=True)
class BodyBoxes:
    """Oriented bounding boxes of the robots, for culling: box ``k`` is ``centres[k] + rotations[k] @ q``
    for ``lo <= q <= hi``. ``centres (N, 3)`` m, ``rotations (N, 3, 3)`` body to world, ``lo, hi (3,)``
    m shared by all robots, or ``(N, 3)`` per robot when their shapes differ (beacon landmarks).

    ``part_lo, part_hi (K, 3)`` (or ``(N, K, 3)``): optional tighter boxes, one per collision shape
    (link), in the same body frame and inside ``lo..hi``; a ray that misses all of them cannot hit
    the robot.
    """

    centres: np.ndarray
    rotations: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    part_lo: np.ndarray | None = None
    part_hi: np.ndarray | None = None

    @property
    def per_robot(self) -> bool:
        """True when every robot has its own ``lo, hi`` (and parts)."""
        return np.ndim(self.lo) == 2

    def corners(self) -> np.ndarray:
        """World coordinates ``(N, 8, 3)`` of every box's corners."""
        n = len(self.centres)
        lo, hi = np.broadcast_to(self.lo, (n, 3)), np.broadcast_to(self.hi, (n, 3))
        bits = np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, 8).T
        q = lo[:, None, :] + bits[None] * (hi - lo)[:, None, :]  # (N, 8, 3) body frame
        return self.centres[:, None, :] + np.einsum("nab,nkb->nka", self.rotations, q)

    @classmethod
    def cylinders(cls, positions: np.ndarray, radius_m: float, top_m: float) -> BodyBoxes:
        """World-aligned boxes around upright bounding cylinders at ``positions (N, 2)``."""
        n = len(positions)
        return cls(
            np.column_stack([positions, np.zeros(n)]),
            np.broadcast_to(np.eye(3), (n, 3, 3)),
            np.array([-radius_m, -radius_m, -0.01]),
            np.array([radius_m, radius_m, top_m]),
        )


def inverse_direction(direction: np.ndarray) -> np.ndarray:
    """``1 / direction`` with 0 replaced by 1e300, so a ray parallel to a slab gets +-inf-like bounds
    (kept iff its origin lies between the slab's planes) instead of NaN."""
    d = np.where(direction == 0, 1e-300, direction)
    return 1.0 / d


def slab_intersection(origin, inv_direction, lo, hi, t_min, t_max):
    """Ray-box intersection by the slab method: where ``origin + t * direction`` (box frame) lies in
    ``lo <= q <= hi`` (``(3,)``, or ``(3, M)`` one box per ray), clipped to ``[t_min, t_max]``.
    ``origin, inv_direction (3, M)``, axis first
    (contiguous rows are fast in numpy); ``inv_direction`` from :func:`inverse_direction` of unit
    directions, so ``t`` is in metres. Returns ``t_enter, t_exit (M,)``; a ray meets the box iff
    ``t_enter < t_exit``."""
    t_enter, t_exit = t_min, t_max
    for a in range(3):
        t1 = (lo[a] - origin[a]) * inv_direction[a]
        t2 = (hi[a] - origin[a]) * inv_direction[a]
        t_enter = np.maximum(t_enter, np.minimum(t1, t2))
        t_exit = np.minimum(t_exit, np.maximum(t1, t2))
    return t_enter, t_exit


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
        # where a ray meets the ground plane z = 0, if before range_m
        with np.errstate(divide="ignore"):
            ground = np.where(el < 0, c.height_m / np.sin(-el), np.inf)
        self._ground_end = np.minimum(self._end, ground)

    # ---- which rays to cast -------------------------------------------------------------
    def _pair_rectangles(self, positions: np.ndarray, headings: np.ndarray, boxes: BodyBoxes):
        """Ring x azimuth index rectangles that can reach another robot's box.

        Each box is bounded by an upright cylinder around its corners (so tilted or lifted
        robots are covered). Returns arrays over (observer i, target j) pairs:
        ``i, j, ring_lo, n_rings, az_lo, n_az``.
        """
        c = self.config
        n = len(positions)
        res = 2 * np.pi / self.n_azimuth
        h0 = c.height_m
        corners = boxes.corners()  # (N, 8, 3)
        centre = corners[:, :, :2].mean(axis=1)
        radius = np.linalg.norm(corners[:, :, :2] - centre[:, None], axis=-1).max(axis=1)
        z_lo = np.maximum(corners[:, :, 2].min(axis=1), 0.0)  # rays end at the ground
        z_hi = corners[:, :, 2].max(axis=1)
        diff = centre[None, :, :] - positions[:, None, :]  # [i, j] = c_j - p_i
        dist = np.linalg.norm(diff, axis=-1)
        ii, jj = np.nonzero((dist - radius[None] <= c.range_m) & ~np.eye(n, dtype=bool))
        d, rb = dist[ii, jj], radius[jj]
        bearing = np.arctan2(diff[ii, jj, 1], diff[ii, jj, 0]) - headings[ii]
        inside = d <= rb  # the sensor is inside the bounding cylinder: every ray may hit
        half = np.arcsin(np.minimum(rb / np.maximum(d, 1e-9), 1.0))
        az_lo = np.floor((bearing - half) / res).astype(np.int64)
        n_az = np.ceil((bearing + half) / res).astype(np.int64) - az_lo + 1
        near, far = np.maximum(d - rb, 1e-3), d + rb
        lo, hi = z_lo[jj] - h0, z_hi[jj] - h0  # heights relative to the sensor
        tan_lo = lo / np.where(lo < 0, near, far)
        tan_hi = hi / np.where(hi > 0, near, far)
        t = np.tan(self.elevations)  # increasing
        ring_lo = np.searchsorted(t, tan_lo - 1e-9, side="left")
        n_rings = np.searchsorted(t, tan_hi + 1e-9, side="right") - ring_lo
        az_lo[inside], n_az[inside] = 0, self.n_azimuth
        ring_lo[inside], n_rings[inside] = 0, c.n_rings
        n_az = np.minimum(n_az, self.n_azimuth)
        keep = n_rings > 0
        return ii[keep], jj[keep], ring_lo[keep], n_rings[keep], az_lo[keep], n_az[keep]

    def _expand(self, ii, jj, ring_lo, n_rings, az_lo, n_az):
        """All (pair, ray index) couples inside the pair rectangles, observer-major."""
        count = n_rings * n_az
        pair = np.repeat(np.arange(len(count)), count)
        q = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
        ring = ring_lo[pair] + q // n_az[pair]
        az = (az_lo[pair] + q % n_az[pair]) % self.n_azimuth
        return pair, ring * self.n_azimuth + az

    def segments(self, positions, headings, boxes: BodyBoxes | None = None):
        """The ray segments to cast: ``owner, ray, start_m, end_m`` (distances along each ray).

        :meth:`segments_with_entry` also gives where each first enters a box.
        """
        return self.segments_with_entry(positions, headings, boxes)[:4]

    def segments_with_entry(self, positions, headings, boxes: BodyBoxes | None = None):
        """``owner, ray, start_m, end_m, entry_m``: the segments and their first box entry (m).

        Full scan (culling off): every ray from ``min_range_m`` to ``range_m``. Culling keeps only
        the rays that pass through another robot's oriented bounding box before they reach the
        ground plane and, when ``boxes`` has per-link boxes, through one of those; it ends each
        at its last box exit (or the ground): beyond that a ray can meet nothing but the ground
        (whose returns are removed) or empty space, so the returned points are those of the full
        scan. The start stays at ``min_range_m``: Bullet's
        ray-vs-convex result moves by up to centimetres when the start moves, but by < 1e-12 m
        when only the end does.
        """
        c = self.config
        n = len(positions)
        if not c.culling:
            owner = np.repeat(np.arange(n), self.rays_per_scan)
            ray = np.tile(np.arange(self.rays_per_scan), n)
            return owner, ray, self._start[ray], self._end[ray], self._start[ray]
        if boxes is None:
            boxes = BodyBoxes.cylinders(positions, self.body_radius_m, self.body_top_m)
        ii, jj, *rect = self._pair_rectangles(positions, headings, boxes)
        pair, ray = self._expand(ii, jj, *rect)
        # per pair: observer body frame -> target box frame, and the sensor origin in the box frame
        ch, sh = np.cos(headings[ii]), np.sin(headings[ii])
        rz = np.zeros((len(ii), 3, 3))
        rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = ch, -sh, sh, ch, 1.0
        rot_t = boxes.rotations[jj].transpose(0, 2, 1)
        m = rot_t @ rz
        origin = np.column_stack([positions[ii], np.full(len(ii), c.height_m)])
        ol = np.einsum("kab,kb->ka", rot_t, origin - boxes.centres[jj])
        # ray directions and origins in the target's box frame
        inv_d = inverse_direction(np.einsum("kab,kb->ak", m[pair], self._dir_body[ray]))
        o_box = np.ascontiguousarray(ol[pair].T)  # (3, M)
        # per-ray box bounds (3, M) when the robots' shapes differ, else the shared (3,)
        per_ray = (lambda a: np.ascontiguousarray(a[jj[pair]].T)) if boxes.per_robot else None
        t_enter, t_exit = slab_intersection(
            o_box,
            inv_d,
            per_ray(boxes.lo) if per_ray else boxes.lo,
            per_ray(boxes.hi) if per_ray else boxes.hi,
            self._start[ray],
            self._ground_end[ray],
        )
        hit = np.flatnonzero(t_enter < t_exit)
        pair, ray, t_enter, t_exit = pair[hit], ray[hit], t_enter[hit], t_exit[hit]
        if boxes.part_lo is not None:  # keep rays that meet a link's box; end at the last link exit
            o_box, inv_d, t_start = o_box[:, hit], inv_d[:, hit], self._start[ray]
            end = np.full(len(ray), -np.inf)
            entry = np.full(len(ray), np.inf)
            for k in range(boxes.part_lo.shape[-2]):
                if per_ray:
                    lo, hi = per_ray(boxes.part_lo[:, k]), per_ray(boxes.part_hi[:, k])
                else:
                    lo, hi = boxes.part_lo[k], boxes.part_hi[k]
                t_in, t_out = slab_intersection(o_box, inv_d, lo, hi, t_start, t_exit)
                meets = t_in < t_out
                end = np.where(meets & (t_out > end), t_out, end)
                entry = np.where(meets & (t_in < entry), t_in, entry)
            hit = np.flatnonzero(end > -np.inf)
            pair, ray, t_enter, t_exit = pair[hit], ray[hit], entry[hit], end[hit]
        key = ii[pair] * self.rays_per_scan + ray
        order = np.argsort(key, kind="stable")
        key, t_enter, t_exit = key[order], t_enter[order], t_exit[order]
        first = np.flatnonzero(np.r_[True, key[1:] != key[:-1]]) if len(key) else key[:0]
        end = np.maximum.reduceat(t_exit, first) if len(first) else t_exit[:0]
        entry = np.minimum.reduceat(t_enter, first) if len(first) else t_enter[:0]
        key = key[first]
        ray = key % self.rays_per_scan
        return key // self.rays_per_scan, ray, self._start[ray], end, entry

    def trim_to_kept(self, owner, ray, start_m, end_m, entry_m, noise=None, keep=None):
        """Shorten culled segments to where a return can pass the height filter; drop the rest.

        A return at true range ``r`` along a ray of elevation ``el < 0`` is reported at height
        ``height_m + sin(el) (r + noise)`` and removed below ``ground_filter_m``, i.e. beyond
        ``r_keep = (height_m - ground_filter_m) / sin(-el) - noise``. Whatever a ray meets first
        beyond ``r_keep`` is removed, so its segment may end there (Bullet's hit along a ray does
        not move when only the end does); a ray that enters no box before ``r_keep``
        (``entry_m``, from :meth:`segments_with_entry`), or whose return dropout removes (``keep``
        False), is not cast. ``noise (M,)`` m and ``keep (M,)`` are the per-ray draws of
        :meth:`scan` (None: noise off, no dropout). Returns the kept ``owner, ray, start_m, end_m``.
        """
        c = self.config
        sin_el = self._dir_body[ray, 2]
        with np.errstate(divide="ignore"):
            r_keep = np.where(
                sin_el < 0, (c.height_m - c.ground_filter_m) / np.maximum(-sin_el, 0.0), np.inf
            )
        if noise is not None:
            r_keep = r_keep - noise
        end = np.minimum(end_m, r_keep)
        cast = (end > start_m) & (entry_m < end)
        if keep is not None:
            cast &= keep
        return owner[cast], ray[cast], start_m[cast], end[cast]

    # ---- casting ------------------------------------------------------------------------
    def endpoints(self, positions, headings, owner, ray, start_m, end_m):
        """World start and end points ``(M, 3)`` of the segments ``owner, ray, start_m, end_m``."""
        cos, sin = np.cos(headings[owner]), np.sin(headings[owner])
        db = self._dir_body[ray]
        dirs = np.stack(
            [cos * db[:, 0] - sin * db[:, 1], sin * db[:, 0] + cos * db[:, 1], db[:, 2]], axis=1
        )
        origin = np.column_stack([positions[owner], np.full(len(ray), self.config.height_m)])
        return origin + dirs * start_m[:, None], origin + dirs * end_m[:, None]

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
        boxes: BodyBoxes | None = None,
    ):
        """Cast the scan of every robot. Returns body-frame hit points ``(M, 3)`` and their owner ``(M,)``.

        ``boxes``: the robots' oriented bounding boxes (:meth:`World.body_boxes`) for culling;
        without them a box around each robot's bounding cylinder is used. Ground returns and
        points below ``ground_filter_m`` are removed.
        """
        c = self.config
        n = len(positions)
        noise = (
            rng.standard_normal((n, self.rays_per_scan)) * c.noise_std_m
            if c.noise_std_m > 0
            else None
        )
        keep = rng.random((n, self.rays_per_scan)) >= c.dropout if c.dropout > 0 else None
        owner, ray, s0, s1, entry = self.segments_with_entry(positions, headings, boxes)
        if c.culling:
            owner, ray, s0, s1 = self.trim_to_kept(
                owner,
                ray,
                s0,
                s1,
                entry,
                None if noise is None else noise[owner, ray],
                None if keep is None else keep[owner, ray],
            )
        if len(ray) == 0:
            return np.zeros((0, 3)), owner
        ids, frac = self._cast(client, *self.endpoints(positions, headings, owner, ray, s0, s1))
        db = self._dir_body[ray]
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

    def occupancy_maps(
        self, client, positions, headings, rng, ground_id: int = 0, boxes: BodyBoxes | None = None
    ) -> np.ndarray:
        """``uint8 (N, 100, 100)`` egocentric maps, each from that robot's own returns only."""
        pts, owner = self.scan(client, positions, headings, rng, ground_id, boxes)
        return occupancy_maps(pts[:, :2], owner, len(positions), MAP_SIZE, RESOLUTION_M)
