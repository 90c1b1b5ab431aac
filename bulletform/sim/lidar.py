"""Velodyne VLP-16 emulation with ``rayTestBatch`` and exact ray culling.

A scan has ``n_rings`` elevation rings x ``360 / azimuth_resolution`` azimuths, fixed to the robot
body. Rays start ``min_range_m`` (horizontally) from the sensor axis, outside the robot's own
footprint, so a robot never sees itself. Culling is exact: it casts only the rays that pass
through the bounding box of one of another robot's links (chassis, wheels, caster, sensor)
before meeting the ground plane, each ending at its last box exit; every other ray, and every
ray beyond that point, can only hit the ground (removed by the height filter) or nothing, so
the maps equal the full scan's. Segments are also cut where their return would fall below the
height filter (never inside a link: Bullet now and then misses a shape a ray ends in), and rays
that meet no link's outer shape are not cast. The per-ray geometry runs compiled
(:mod:`bulletform.sim.culling_kernel`). By default (``skip_redundant``) a ray that surely hits
within a known short stretch (it passes through a shape inside a link,
:mod:`bulletform.sim.link_shapes`) is not cast when every map cell that stretch can mark is
already marked by a cast ray (:meth:`Lidar.occupancy_maps`); the maps stay the full scan's.
Noise and dropout are drawn for every ray of the full scan, so culling does not change the
random stream either.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np
import pybullet as p

from bulletform.constants import FOOTPRINT_RADIUS_M, LIDAR_HEIGHT_M, ROBOT_TOP_M
from bulletform.impairments import spurious_maps
from bulletform.occupancy import MAP_SIZE, RESOLUTION_M, cell_indices, occupancy_maps
from bulletform.sim.culling_kernel import candidate_links, leave_links, shape_table
from bulletform.sim.draw_ahead import DrawAhead

MAX_RAYS_PER_BATCH = 16383  # rayTestBatch loses/mangles results at 16384


@dataclass(frozen=True)
class Scan:
    """One sweep of every robot's LIDAR: its returns, from which each robot's map is made."""

    points: np.ndarray
    """``(M, 3)`` m, each return in its owner's body frame (x forward, y left, z up from the ground)"""
    owner: np.ndarray
    """``(M,)`` the robot whose LIDAR made each return"""
    num_robots: int
    ring: np.ndarray | None = None
    """``(M,)`` each return's ring, 0 = the lowest elevation (-15 deg)"""
    height_m: float = LIDAR_HEIGHT_M
    """the sensor's optical centre above the ground (m): the sensor frame's origin in the body's"""

    def padded(self, width: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``float32 (N, R, 4)`` each robot's returns in its sensor frame (x forward, y left, z up
        from the optical centre, m) with their ring, in the order cast (ring, then azimuth),
        zero beyond its count; and ``int32 (N,)`` the counts. R: ``width``, else the most any
        robot has."""
        if self.ring is None:
            raise ValueError("this scan has no rings: make it with Lidar.scan")
        n = self.num_robots
        counts = np.bincount(self.owner, minlength=n).astype(np.int32)
        most = int(counts.max(initial=0))
        if width is not None and most > width:
            raise ValueError(f"a robot has {most} returns, more than width = {width}")
        out = np.zeros((n, most if width is None else width, 4), np.float32)
        order = np.argsort(self.owner, kind="stable")
        slot = np.arange(len(order)) - np.repeat(np.cumsum(counts) - counts, counts)
        rows = self.owner[order]
        out[rows, slot, :3] = self.points[order] - [0.0, 0.0, self.height_m]
        out[rows, slot, 3] = self.ring[order]
        return out, counts

    def maps(self) -> np.ndarray:
        """``uint8 (N, 100, 100)``: each robot's occupancy map o_i(t) from its own returns (0.1 m cells)."""
        return occupancy_maps(
            self.points[:, :2], self.owner, self.num_robots, MAP_SIZE, RESOLUTION_M
        )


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
    dead_rings: tuple[int, ...] = ()  # rings (0 = lowest elevation) that return nothing
    height_m: float = LIDAR_HEIGHT_M  # optical centre above ground
    min_range_m: float = 0.30  # rays start this far out (horizontal), beyond the own footprint
    ground_filter_m: float = 0.05  # returns below this height are ground and removed
    culling: bool = True  # cast only rays that can hit another robot (exact)
    num_threads: int = 0  # rayTestBatch threads (0 = all cores)
    # with culling: do not cast rays that can only mark cells other rays mark (same maps)
    skip_redundant: bool = True
    # with skip_redundant: also cast one ray per cell that a sure hit marks (a check of Bullet
    # against the geometry; the maps are the same), instead of marking those cells uncast
    check_known: bool = False

    def __post_init__(self):
        if self.n_rings < 1 or self.azimuth_resolution_deg <= 0 or self.range_m <= self.min_range_m:
            raise ValueError(f"invalid LIDAR geometry: {self}")
        if self.noise_std_m < 0 or not 0 <= self.dropout < 1:
            raise ValueError(f"noise_std_m must be >= 0 and dropout in [0, 1): {self}")
        object.__setattr__(self, "dead_rings", tuple(self.dead_rings))
        if any(not 0 <= r < self.n_rings for r in self.dead_rings):
            raise ValueError(f"dead_rings must lie in 0..{self.n_rings - 1}: {self.dead_rings}")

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
        d = asdict(self)
        d["dead_rings"] = list(self.dead_rings)
        return d


@dataclass(frozen=True)
class BodyBoxes:
    """Oriented bounding boxes of the robots, for culling: box ``k`` is ``centres[k] + rotations[k] @ q``
    for ``lo <= q <= hi``. ``centres (N, 3)`` m, ``rotations (N, 3, 3)`` body to world, ``lo, hi (3,)``
    m shared by all robots, or ``(N, 3)`` per robot when their shapes differ (beacon landmarks).

    ``part_lo, part_hi (K, 3)`` (or ``(N, K, 3)``): optional tighter boxes, one per collision shape
    (link), in the same body frame and inside ``lo..hi``; a ray that misses all of them cannot hit
    the robot. ``inner``, ``outer``: optional, per part, a shape that every ray through it surely
    hits, and one outside which no ray hits it (:mod:`bulletform.sim.link_shapes`), shared by all
    robots.
    """

    centres: np.ndarray
    rotations: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    part_lo: np.ndarray | None = None
    part_hi: np.ndarray | None = None
    inner: tuple | None = None  # per part: its inner shape (sim.link_shapes) or None
    outer: tuple | None = None  # per part: its outer shape (sim.link_shapes) or None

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


def clear_of_links(end_m: np.ndarray, links) -> np.ndarray:
    """Move ray ends ``(M,)`` m that lie inside a link out to where the ray leaves it.

    ``links = (segment, t_in, t_out)``: the stretches ``t_in < t < t_out`` that segment
    ``segment`` spends inside a link's outer shape (:meth:`Lidar.segments_with_bounds`). Bullet
    misses a convex shape now and then when the ray ends inside it (measured: 55 of 48,227 rays
    ending 0-30 cm past their hit inside a link changed their hit; 0 of 21,465 ending outside
    every link), so no cast ray may end inside one. Overlapping stretches (a wheel in the chassis)
    are left in turn; a new end array is returned.
    """
    end = np.array(end_m, dtype=float)
    segment, t_in, t_out = links
    leave_links(end, segment, t_in, t_out)
    return end


def _box_tables(boxes: BodyBoxes, n: int, parts: int):
    """The kernel's box arrays, one row per robot: body box ``lo``, ``hi`` ``(n, 3)`` and link
    boxes ``part_lo``, ``part_hi`` ``(n, parts, 3)`` (contiguous; shared boxes broadcast)."""

    def per_robot(a, shape):
        return np.ascontiguousarray(np.broadcast_to(a, shape))

    if parts == 0:
        part_lo = part_hi = np.zeros((n, 0, 3))
    else:
        part_lo = per_robot(boxes.part_lo, (n, parts, 3))
        part_hi = per_robot(boxes.part_hi, (n, parts, 3))
    return per_robot(boxes.lo, (n, 3)), per_robot(boxes.hi, (n, 3)), part_lo, part_hi


def _one_per_cell(one_cell, owner, ilo, jlo) -> np.ndarray:
    """Indices of one ray per (robot, map cell) among the rays with ``one_cell`` set (the first
    in order): the representatives cast to check a cell known before casting."""
    cell_key = (owner * MAP_SIZE + ilo) * MAP_SIZE + jlo
    rep = np.unique(np.where(one_cell, cell_key, -1), return_index=True)[1]
    return rep[one_cell[rep]]


def _not_all_marked(maps, owner, ilo, ihi, jlo, jhi) -> np.ndarray:
    """Per segment, whether its cell box ``[ilo, ihi] x [jlo, jhi]`` (at most 2 x 2 cells, else
    True) has an in-map cell not yet marked in its robot's map ``maps[owner]``: a segment over
    several cells is redundant only when all of them are marked."""
    need = (ihi - ilo > 1) | (jhi - jlo > 1)
    for ci, cj in ((ilo, jlo), (ilo, jhi), (ihi, jlo), (ihi, jhi)):
        inside = (ci >= 0) & (ci < MAP_SIZE) & (cj >= 0) & (cj < MAP_SIZE)
        marked = maps[owner, ci.clip(0, MAP_SIZE - 1), cj.clip(0, MAP_SIZE - 1)] == 1
        need |= inside & ~marked
    return need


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
        self._start = c.min_range_m / np.cos(el)
        self._end = np.full_like(el, c.range_m)
        # where a ray meets the ground plane z = 0, if before range_m
        with np.errstate(divide="ignore"):
            ground = np.where(el < 0, c.height_m / np.sin(-el), np.inf)
        self._ground_end = np.minimum(self._end, ground)
        self.last_counts: dict[str, int] = {}  # rays per pass of the last skipping map build
        self._ahead = DrawAhead(self._draw)  # the noise draws, made while the physics steps

    # ---- which rays to cast -------------------------------------------------------------
    def _pair_rectangles(self, positions: np.ndarray, headings: np.ndarray, boxes: BodyBoxes):
        """Ring x azimuth index rectangles that can reach another robot's box.

        Azimuths span the bearings of the box's corners, rings the heights of an upright cylinder
        around them (so tilted or lifted robots are covered). Returns arrays over (observer i,
        target j) pairs:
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
        world_bearing = np.arctan2(diff[ii, jj, 1], diff[ii, jj, 0])
        bearing = world_bearing - headings[ii]
        inside = d <= rb  # the sensor is inside the bounding cylinder: every ray may hit
        # outside it, the box's footprint spans the bearings of its corners (within +-90 deg)
        rel = corners[jj, :, :2] - positions[ii, None, :]  # (P, 8, 2)
        off = np.arctan2(rel[..., 1], rel[..., 0]) - world_bearing[:, None]
        off = (off + np.pi) % (2 * np.pi) - np.pi
        az_lo = np.floor((bearing + off.min(axis=1)) / res).astype(np.int64)
        n_az = np.ceil((bearing + off.max(axis=1)) / res).astype(np.int64) - az_lo + 1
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
        az_lo %= self.n_azimuth
        keep = n_rings > 0
        return ii[keep], jj[keep], ring_lo[keep], n_rings[keep], az_lo[keep], n_az[keep]

    def segments(self, positions, headings, boxes: BodyBoxes | None = None):
        """The ray segments to cast: ``owner, ray, start_m, end_m`` (distances along each ray).

        :meth:`segments_with_entry` also gives where each first enters a box.
        """
        return self.segments_with_entry(positions, headings, boxes)[:4]

    def segments_with_entry(self, positions, headings, boxes: BodyBoxes | None = None):
        """``owner, ray, start_m, end_m, entry_m, links``: the segments, their first box entry (m)
        and the stretches they spend inside links (for :meth:`trim_to_kept`).

        :meth:`segments_with_bounds` also gives where each surely hits.
        """
        *seg, _, links = self.segments_with_bounds(positions, headings, boxes, sure=False)
        return (*seg, links)

    def segments_with_bounds(
        self, positions, headings, boxes: BodyBoxes | None = None, sure: bool = True
    ):
        """``owner, ray, start_m, end_m, entry_m, sure_m, links``: the segments, their first link
        entry and their first entry into an inner shape (``boxes.inner``; ``inf`` where none, or
        without inner shapes, or with ``sure=False``, which skips that work). A ray with
        ``sure_m < end_m`` hits a robot in ``[entry_m, sure_m]``. ``links = (segment, t_in, t_out)``
        lists every stretch of a segment inside a link's outer shape (or link box): a cast ray
        must not end inside one (:func:`clear_of_links`).

        Full scan (culling off): every ray from ``min_range_m`` to ``range_m``. Culling keeps only
        the rays that pass through another robot's oriented bounding box before they reach the
        ground plane and, when ``boxes`` has per-link boxes, through one of those (and through
        the link's outer shape, where ``boxes.outer`` gives one); it ends each at its last link
        exit (or the ground): beyond that a ray can meet nothing but the ground
        (whose returns are removed) or empty space, so the returned points are those of the full
        scan. The start stays at ``min_range_m``: Bullet's
        ray-vs-convex result moves by up to centimetres when the start moves, but by < 1e-12 m
        when only the end does, as long as it does not end inside a link (:func:`clear_of_links`).
        """
        n = len(positions)
        if not self.config.culling:
            return self._full_scan_segments(n)
        if boxes is None:
            boxes = BodyBoxes.cylinders(positions, self.body_radius_m, self.body_top_m)
        ii, jj, ring_lo, n_rings, az_lo, n_az = self._pair_rectangles(positions, headings, boxes)
        to_box, ol = self._pair_frames(positions, headings, boxes, ii, jj)
        parts = 0 if boxes.part_lo is None else boxes.part_lo.shape[-2]
        count, key, entry, end, sure_m, n_stretch, stretch_of, t_in, t_out = candidate_links(  # type: ignore[call-arg]  # a numba kernel: its stub takes no arguments
            ii,
            jj,
            ring_lo,
            n_rings,
            az_lo,
            n_az,
            to_box,
            ol,
            self._dir_body,
            self._start,
            self._ground_end,
            self.n_azimuth,
            *_box_tables(boxes, n, parts),
            *shape_table(boxes.outer, parts),
            *shape_table(boxes.inner if sure else None, parts),
            sure,
        )
        return self._one_segment_per_ray(
            count,
            key,
            entry,
            end,
            sure_m,
            stretch_of[:n_stretch],
            t_in[:n_stretch],
            t_out[:n_stretch],
        )

    def _full_scan_segments(self, n: int):
        """:meth:`segments_with_bounds` with culling off: every ray of every robot, whole."""
        owner = np.repeat(np.arange(n), self.rays_per_scan)
        ray = np.tile(np.arange(self.rays_per_scan), n)
        start = self._start[ray]
        none = (np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0))
        return owner, ray, start, self._end[ray], start, np.full(len(ray), np.inf), none

    def _pair_frames(self, positions, headings, boxes: BodyBoxes, ii, jj):
        """Per (observer ``ii``, target ``jj``) pair: the rotation from the observer's body frame
        to the target box's frame ``(P, 3, 3)``, and the sensor origin in the box frame ``(P, 3)`` m."""
        ch, sh = np.cos(headings[ii]), np.sin(headings[ii])
        rz = np.zeros((len(ii), 3, 3))
        rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = ch, -sh, sh, ch, 1.0
        rot_t = boxes.rotations[jj].transpose(0, 2, 1)
        origin = np.column_stack([positions[ii], np.full(len(ii), self.config.height_m)])
        ol = np.einsum("kab,kb->ka", rot_t, origin - boxes.centres[jj])
        return np.ascontiguousarray(rot_t @ rz), np.ascontiguousarray(ol)

    def _one_segment_per_ray(self, count, key, entry, end, sure_m, stretch_of, t_in, t_out):
        """The kernel's ``count`` (observer, ray, target) candidates merged into one segment per
        (observer, ray): the first entry and the last exit over its targets, and the link
        stretches renumbered by segment; :meth:`segments_with_bounds`' return."""
        key, entry, end, sure_m = key[:count], entry[:count], end[:count], sure_m[:count]
        order = np.argsort(key, kind="stable")
        key, entry, end, sure_m = key[order], entry[order], end[order], sure_m[order]
        new = np.r_[True, key[1:] != key[:-1]] if count else np.zeros(0, dtype=bool)
        first = np.flatnonzero(new)
        reduce = lambda op, a: op.reduceat(a, first) if count else a[:0]  # noqa: E731
        end, entry, sure_m = (
            reduce(np.maximum, end),
            reduce(np.minimum, entry),
            reduce(np.minimum, sure_m),
        )
        segment_of = np.empty(count, dtype=np.int64)
        segment_of[order] = np.cumsum(new) - 1
        links = (segment_of[stretch_of], t_in, t_out)
        key = key[first]
        ray = key % self.rays_per_scan
        return key // self.rays_per_scan, ray, self._start[ray], end, entry, sure_m, links

    def trim_to_kept(self, owner, ray, start_m, end_m, entry_m, links, noise=None, keep=None):
        """Shorten culled segments to where a return can pass the height filter; drop the rest.

        A return at true range ``r`` along a ray of elevation ``el < 0`` is reported at height
        ``height_m + sin(el) (r + noise)`` and removed below ``ground_filter_m``, i.e. beyond
        ``r_keep = (height_m - ground_filter_m) / sin(-el) - noise``. Whatever a ray meets first
        beyond ``r_keep`` is removed, so its segment may end there, or where it leaves the link
        it is in at ``r_keep`` (``links``, see :func:`clear_of_links`); a ray that enters no box
        before ``r_keep`` (``entry_m``, from :meth:`segments_with_entry`), or whose return
        dropout removes (``keep`` False), is not cast. ``noise (M,)`` m and ``keep (M,)`` are the
        per-ray draws of :meth:`scan` (None: noise off, no dropout). Returns the kept
        ``owner, ray, start_m, end_m``.
        """
        cast, end = self._kept(ray, start_m, end_m, entry_m, noise, keep)
        end = clear_of_links(end, links)
        return owner[cast], ray[cast], start_m[cast], end[cast]

    def _kept(self, ray, start_m, end_m, entry_m, noise, keep):
        """:meth:`trim_to_kept`'s mask of rays to cast and their trimmed ends (all M rays)."""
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
        return cast, end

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

    def false_returns(self, rng: np.random.Generator, n: int, rate: float) -> np.ndarray:
        """``uint8 (n, 100, 100)`` cells of spurious returns: each ray of each of ``n`` robots
        returns, with probability ``rate``, a hit at a uniform range along it
        (:func:`bulletform.impairments.spurious_maps`, ground filter as for real returns)."""
        c = self.config
        return spurious_maps(
            rng, n, rate, self._dir_body, self._start, self._end, c.height_m, c.ground_filter_m
        )

    def prefetch_draws(self, rng: np.random.Generator, n: int) -> None:
        """Start drawing the next scan's noise and dropout (for ``n`` robots, from ``rng``) in a
        worker thread, e.g. while the physics steps; the scan then uses them if ``rng`` has not
        moved since (:class:`~bulletform.sim.draw_ahead.DrawAhead`), so the maps and the random
        stream are the same as without."""
        c = self.config
        if c.noise_std_m > 0 or c.dropout > 0 or c.dead_rings:
            self._ahead.start(rng, n, c)

    def _draws(self, rng: np.random.Generator, n: int):
        """Range noise ``(n, rays_per_scan)`` m (None when off) and dropout keep mask (None when off),
        drawn for every ray of the full scan (ahead of time if :meth:`prefetch_draws` started them)."""
        return self._ahead(rng, n, self.config)

    def _draw(self, rng: np.random.Generator, n: int, c: LidarConfig):
        """:meth:`_draws` with config ``c``."""
        noise = None
        if c.noise_std_m > 0:
            noise = rng.standard_normal((n, self.rays_per_scan))
            noise *= c.noise_std_m
        keep = rng.random((n, self.rays_per_scan)) >= c.dropout if c.dropout > 0 else None
        if c.dead_rings:  # not random: the same rays of every robot return nothing
            keep = np.ones((n, self.rays_per_scan), bool) if keep is None else keep
            for r in c.dead_rings:
                keep[:, r * self.n_azimuth : (r + 1) * self.n_azimuth] = False
        return noise, keep

    def _returns(self, client, positions, headings, owner, ray, s0, s1, noise, keep, ground_id):
        """Cast segments; body-frame return points ``(M, 3)``, their owner and ``bool (M,)`` which
        rays returned (robot hit, kept by dropout and the height filter)."""
        ids, frac = self._cast(client, *self.endpoints(positions, headings, owner, ray, s0, s1))
        hit = (ids >= 0) & (ids != ground_id)
        if keep is not None:
            hit &= keep[owner, ray]
        rng_m = s0 + frac * (s1 - s0)
        if noise is not None:
            rng_m = rng_m + noise[owner, ray]
        pts = self._dir_body[ray] * rng_m[:, None]  # body frame: the body-frame direction
        pts[:, 2] += self.config.height_m
        hit &= pts[:, 2] >= self.config.ground_filter_m
        return pts, hit

    def scan(self, world, rng: np.random.Generator, poses=None) -> Scan:
        """Every robot's returns in the pybullet ``world`` (a :class:`~bulletform.sim.world.World`:
        its robots' poses, link boxes and ground), culled exactly; ``Scan.maps()`` makes the
        maps. Noise and dropout are drawn from ``rng``; ``poses``: ``world.poses()`` if the
        caller has just read them."""
        pos, head = world.poses() if poses is None else poses
        pts, owner, ray = self._returns_of_rays(
            world.client, pos, head, rng, world.ground, world.body_boxes()
        )
        return Scan(pts, owner, len(pos), ray // self.n_azimuth, self.config.height_m)

    def maps(self, world, rng: np.random.Generator, poses=None) -> np.ndarray:
        """``uint8 (N, 100, 100)``: the maps ``scan(world, rng).maps()`` gives, by the fastest
        exact path (:meth:`occupancy_maps`: rays whose cells are already marked are not cast);
        ``poses``: ``world.poses()`` if the caller has just read them."""
        pos, head = world.poses() if poses is None else poses
        return self.occupancy_maps(world.client, pos, head, rng, world.ground, world.body_boxes())

    def returns(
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
        pts, owner, _ = self._returns_of_rays(client, positions, headings, rng, ground_id, boxes)
        return pts, owner

    def _returns_of_rays(self, client, positions, headings, rng, ground_id=0, boxes=None):
        """:meth:`returns` and each return's ray (ring-major: ring ``ray // n_azimuth``)."""
        c = self.config
        noise, keep = self._draws(rng, len(positions))
        owner, ray, s0, s1, entry, links = self.segments_with_entry(positions, headings, boxes)
        if c.culling:
            owner, ray, s0, s1 = self.trim_to_kept(
                owner,
                ray,
                s0,
                s1,
                entry,
                links,
                None if noise is None else noise[owner, ray],
                None if keep is None else keep[owner, ray],
            )
        if len(ray) == 0:
            return np.zeros((0, 3)), owner, ray
        pts, hit = self._returns(
            client, positions, headings, owner, ray, s0, s1, noise, keep, ground_id
        )
        return pts[hit], owner[hit], ray[hit]

    def occupancy_maps(
        self, client, positions, headings, rng, ground_id: int = 0, boxes: BodyBoxes | None = None
    ) -> np.ndarray:
        """``uint8 (N, 100, 100)`` egocentric maps, each from that robot's own returns only.

        With culling, ``skip_redundant`` and inner shapes in ``boxes``, rays whose return can
        only mark cells that cast rays already marked (or fall outside the map) are not cast
        (:meth:`_redundant_maps`); the maps are the same.
        """
        n = len(positions)
        c = self.config
        if c.culling and c.skip_redundant and boxes is not None and boxes.inner is not None:
            return self._redundant_maps(client, positions, headings, rng, ground_id, boxes)
        pts, owner = self.returns(client, positions, headings, rng, ground_id, boxes)
        return occupancy_maps(pts[:, :2], owner, n, MAP_SIZE, RESOLUTION_M)

    def _cell_box(self, ray, near_m, far_m):
        """The map cells ``ilo, ihi, jlo, jhi`` (inclusive, possibly outside the map) spanned by
        each ray ``ray`` between ranges ``near_m`` and ``far_m`` in its robot's body frame."""
        db = self._dir_body[ray, :2]
        i0, j0, _ = cell_indices(db * near_m[:, None])
        i1, j1, _ = cell_indices(db * far_m[:, None])
        return np.minimum(i0, i1), np.maximum(i0, i1), np.minimum(j0, j1), np.maximum(j0, j1)

    def _known_segments(self, positions, headings, boxes, noise, keep):
        """The height-trimmed segments to consider casting, each with ``known`` (its first hit
        is a robot at a range in ``[entry, hit_end]``, before noise) and its cast end (a known
        ray ends where it leaves the links it is in at its hit); ``nz``: each one's range noise.
        Returns ``owner, ray, start_m, cast_end_m, entry_m, known, hit_end_m, nz``."""
        owner, ray, s0, s1, entry, sure, links = self.segments_with_bounds(
            positions, headings, boxes
        )
        nz = None if noise is None else noise[owner, ray]
        cast, end = self._kept(ray, s0, s1, entry, nz, None if keep is None else keep[owner, ray])
        known = sure < end  # the first hit is a robot at [entry, sure], inside the segment
        hit_end = np.minimum(sure, end)
        cast_end = clear_of_links(hit_end, links)
        nz = np.zeros(int(cast.sum())) if nz is None else nz[cast]
        return tuple(a[cast] for a in (owner, ray, s0, cast_end, entry, known, hit_end)) + (nz,)

    def _redundant_maps(self, client, positions, headings, rng, ground_id, boxes):
        """Maps from the culled, height-trimmed segments, casting in two passes.

        A ray with ``sure_m < end`` (:meth:`segments_with_bounds`) returns a point at a range in
        ``[entry_m, sure_m] + noise``: a short segment whose cells are known before casting.
        A known ray whose segment lies in one map cell marks that cell without being cast (its
        return lies in the cell whatever it meets first, and passes the height filter and
        dropout by construction); with ``check_known``, one such ray per (robot, cell) is cast
        instead, and the rest of the cell's rays if it misses (never seen). Pass 1 casts every
        other ray; pass 2 the rays whose segment spans cells not all marked after pass 1. Rays whose segment
        lies outside the map are not cast, and a known ray ends where it leaves the link(s) it is
        in at ``sure_m`` (:func:`clear_of_links`; Bullet tests every link box a ray passes, so
        shorter rays cost less).
        ``self.last_counts`` says how many rays went where.
        """
        n = len(positions)
        noise, keep = self._draws(rng, n)
        owner, ray, s0, end, entry, known, hit_end, nz = self._known_segments(
            positions, headings, boxes, noise, keep
        )
        ilo, ihi, jlo, jhi = self._cell_box(ray, entry + nz, hit_end + nz)
        outside = (ihi < 0) | (ilo >= MAP_SIZE) | (jhi < 0) | (jlo >= MAP_SIZE)
        one_cell = known & (ilo == ihi) & (jlo == jhi) & ~outside
        spans = known & ~one_cell & ~outside
        maps = np.zeros((n, MAP_SIZE, MAP_SIZE), dtype=np.uint8)
        first = ~known
        if self.config.check_known:
            rep = _one_per_cell(one_cell, owner, ilo, jlo)
            first[rep] = True
        else:
            rep = np.zeros(0, dtype=np.int64)
            maps[owner[one_cell], ilo[one_cell], jlo[one_cell]] = 1

        def cast_into(sel):
            sel = np.flatnonzero(sel)
            if len(sel):
                args = (owner[sel], ray[sel], s0[sel], end[sel], noise, keep, ground_id)
                pts, hit = self._returns(client, positions, headings, *args)
                maps[:] |= occupancy_maps(pts[hit, :2], owner[sel][hit], n, MAP_SIZE, RESOLUTION_M)
            return len(sel)

        n1 = cast_into(first)
        missed = np.zeros(len(ray), dtype=bool)
        if self.config.check_known:  # a representative missed its cell (never seen): cast the rest
            missed = (
                one_cell
                & ~first
                & (maps[owner, ilo.clip(0, MAP_SIZE - 1), jlo.clip(0, MAP_SIZE - 1)] == 0)
            )
        n2 = cast_into(missed | (spans & _not_all_marked(maps, owner, ilo, ihi, jlo, jhi)))
        self.last_counts = {
            "segments": int(len(ray)),
            "pass1": n1,
            "pass2": n2,
            "representatives": int(len(rep)),
            "missed_cells": int(missed.sum()),
        }
        return maps
