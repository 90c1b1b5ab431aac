"""LIDAR geometry, occlusion, ground removal, and culling == full scan."""

import re

import numpy as np
import pytest

from bulletform.occupancy import cell_indices, occupancy_maps
from bulletform.sim.lidar import MAX_RAYS_PER_BATCH, Lidar, LidarConfig
from bulletform.sim.world import BODY_URDFS, World

NOISELESS = dict(noise_std_m=0.0)


def scan_maps(
    positions, headings, culling=True, seed=0, boxes=True, fixed=None, landmark="robot", **cfg
):
    world = World(landmark_body=landmark)
    try:
        world.build(
            np.asarray(positions, float),
            np.asarray(headings, float),
            np.zeros(len(positions), bool) if fixed is None else np.asarray(fixed, bool),
        )
        pos, head = world.poses()
        lidar = Lidar(LidarConfig(culling=culling, **cfg))
        return lidar.occupancy_maps(
            world.client,
            pos,
            head,
            np.random.default_rng(seed),
            world.ground,
            world.body_boxes() if boxes else None,
        )
    finally:
        world.close()


def test_cell_convention_by_hand():
    i, j, inside = cell_indices(np.array([[0.0, 0.0], [0.05, -0.05], [-5.0, 4.99], [5.0, 0.0]]))
    assert list(i[:3]) == [50, 50, 0] and list(j[:3]) == [50, 49, 99]
    assert list(inside) == [True, True, True, False]
    m = occupancy_maps(np.array([[1.25, -2.0]]), np.array([1]), 2)
    assert m[1, 62, 30] == 1 and m.sum() == 1


def test_lone_robot_sees_nothing_not_even_ground():
    assert scan_maps([[0, 0]], [0.3], **NOISELESS).sum() == 0


@pytest.mark.parametrize("heading", [0.0, np.pi / 2])
def test_neighbour_appears_at_its_body_frame_position(heading):
    # neighbour 3 m ahead of robot 0 (in robot 0's body frame: x = 3, y = 0)
    c, s = np.cos(heading), np.sin(heading)
    pos = [[0.0, 0.0], [3.0 * c, 3.0 * s]]
    maps = scan_maps(pos, [heading, 0.0], **NOISELESS)
    ii, jj = np.nonzero(maps[0])
    x = (ii - 50 + 0.5) * 0.1
    y = (jj - 50 + 0.5) * 0.1
    assert len(ii) > 3
    # returns lie on the near surface of the other robot: within its footprint around (3, 0)
    assert np.all(np.hypot(x - 3.0, y) < 0.35)
    assert np.all(x < 3.0 + 0.05)  # only the visible near side
    # and robot 1 sees robot 0 behind-left of it in its own frame (heading 0 → world offset)
    ii, jj = np.nonzero(maps[1])
    x1, y1 = (ii - 50 + 0.5) * 0.1, (jj - 50 + 0.5) * 0.1
    assert np.all(np.hypot(x1 + 3.0 * c, y1 + 3.0 * s) < 0.35)


def test_occluded_robot_does_not_appear():
    pos = [[0.0, 0.0], [2.0, 0.0], [4.0, 0.0]]  # robot 2 hidden behind robot 1 as seen from robot 0
    maps = scan_maps(pos, [0.0, 0.0, 0.0], **NOISELESS)
    ii, _ = np.nonzero(maps[0])
    x = (ii - 50 + 0.5) * 0.1
    assert len(x) > 0 and np.all(x < 2.5)


def random_scene(rng, n):
    pos = []
    while len(pos) < n:
        q = rng.uniform(-6, 6, 2)
        if all(np.linalg.norm(q - r) > 0.62 for r in pos):
            pos.append(q)
    return np.array(pos), rng.uniform(0, 2 * np.pi, n)


@pytest.mark.slow
@pytest.mark.parametrize("noise", [0.0, 0.03])
def test_culling_equals_full_scan(noise, rng):
    scenes = [random_scene(rng, n) for n in (2, 5, 9)]
    # touching robots, and a robot right at the range limit
    scenes.append((np.array([[0.0, 0.0], [0.62, 0.0], [0.0, 0.63]]), np.array([0.0, 1.0, 2.0])))
    scenes.append((np.array([[0.0, 0.0], [10.1, 0.0], [-9.9, 0.5]]), np.array([0.0, 3.0, 0.2])))
    scenes += [random_scene(rng, 12) for _ in range(2)]  # crowded: many boxes per ray
    returns = 0
    for pos, head in scenes:
        full = scan_maps(pos, head, culling=False, noise_std_m=noise, seed=3)
        fast = scan_maps(pos, head, culling=True, noise_std_m=noise, seed=3)
        cyl = scan_maps(pos, head, culling=True, noise_std_m=noise, seed=3, boxes=False)
        returns += full.sum()
        assert np.array_equal(full, fast)
        assert np.array_equal(full, cyl)
    assert returns > 1000


def test_culling_follows_tilted_robots():
    """Oriented boxes use the full 3-D pose: a robot rolled by 25 deg and pitched by 15 deg."""
    import pybullet as p

    world = World()
    try:
        world.build(np.array([[0.0, 0.0], [1.5, 0.2], [-0.5, 2.0]]), np.zeros(3), np.zeros(3, bool))
        for body, rpy in zip(world.robots[1:], [(0.44, 0.0, 0.7), (0.0, 0.26, -1.2)], strict=True):
            xyz, _ = p.getBasePositionAndOrientation(body, physicsClientId=world.client)
            p.resetBasePositionAndOrientation(
                body,
                [xyz[0], xyz[1], 0.2],
                p.getQuaternionFromEuler(rpy),
                physicsClientId=world.client,
            )
        pos, head = world.poses()
        maps = {}
        for culling in (False, True):
            lidar = Lidar(LidarConfig(culling=culling, noise_std_m=0.0))
            maps[culling] = lidar.occupancy_maps(
                world.client, pos, head, np.random.default_rng(0), world.ground, world.body_boxes()
            )
        assert maps[False][0].sum() > 0
        assert np.array_equal(maps[False], maps[True])
        # and culling really casts fewer rays than the full scan
        owner, *_ = Lidar().segments(pos, head, world.body_boxes())
        assert 0 < len(owner) < 0.2 * 3 * Lidar().rays_per_scan
    finally:
        world.close()


def test_dropout_removes_returns():
    pos = [[0.0, 0.0], [2.0, 0.0]]
    base = scan_maps(pos, [0.0, 0.0], **NOISELESS).sum()
    dropped = scan_maps(pos, [0.0, 0.0], noise_std_m=0.0, dropout=0.9).sum()
    assert dropped < base


def test_config_rejects_nonsense():
    with pytest.raises(ValueError):
        LidarConfig(dropout=1.5)
    with pytest.raises(TypeError):
        LidarConfig.from_any({"rings": 3})


def test_slab_intersection_matches_sampling_along_the_ray(rng):
    """The slab interval equals where densely sampled ray points lie inside the box."""
    from bulletform.sim.culling_kernel import intervals

    lo, hi = np.array([-0.3, -0.2, 0.0]), np.array([0.4, 0.2, 0.25])
    origin = rng.uniform(-2, 2, (3, 400))
    d = rng.normal(size=(3, 400))
    d[:, :20] = np.array([[1.0], [0.0], [0.0]])  # axis-parallel rays
    d /= np.linalg.norm(d, axis=0)
    t_enter, t_exit = intervals(("box", (lo + hi) / 2, (hi - lo) / 2), origin, d, 0.0, 5.0)
    t = np.linspace(0, 5, 20001)
    q = origin[:, :, None] + d[:, :, None] * t  # (3, rays, samples)
    inside = np.all((q >= lo[:, None, None]) & (q <= hi[:, None, None]), axis=0)
    step = t[1] - t[0]
    for k in range(400):
        if inside[k].any():
            ts = t[inside[k]]
            assert t_enter[k] < t_exit[k]
            assert abs(ts.min() - t_enter[k]) <= step and abs(ts.max() - t_exit[k]) <= step
        else:
            assert not t_enter[k] < t_exit[k] - 2 * step  # at most a grazing sliver between samples


def test_link_boxes_cast_fewer_rays_and_return_the_same_points(rng):
    from bulletform.sim.lidar import BodyBoxes

    pos, head = random_scene(rng, 9)
    world = World()
    try:
        world.build(pos, head, np.zeros(len(pos), bool))
        pos, head = world.poses()
        links = world.body_boxes()
        one = BodyBoxes(links.centres, links.rotations, links.lo, links.hi)
        assert links.part_lo.shape == (5, 3)  # chassis, two wheels, caster, sensor
        assert np.all(links.part_lo >= links.lo) and np.all(links.part_hi <= links.hi)
        points = {}
        for name, boxes in (("full", None), ("one box", one), ("links", links)):
            lidar = Lidar(LidarConfig(noise_std_m=0.0, culling=name != "full"))
            pts, owner = lidar.returns(
                world.client, pos, head, np.random.default_rng(0), world.ground, boxes
            )
            order = np.lexsort((*pts.T, owner))
            points[name] = (pts[order], owner[order])
        for name in ("one box", "links"):
            assert np.array_equal(points[name][1], points["full"][1])
            np.testing.assert_allclose(points[name][0], points["full"][0], atol=1e-9)
        assert len(Lidar().segments(pos, head, links)[1]) < len(Lidar().segments(pos, head, one)[1])
    finally:
        world.close()


@pytest.mark.slow
@pytest.mark.parametrize("noise", [0.0, 0.03])
def test_culling_equals_full_scan_with_beacon_landmarks(noise, rng):
    """Beacons (a drum of r = 0.4 m at 0.40-0.80 m) have their own boxes; maps stay exact."""
    scenes = []
    for n in (3, 7, 12):
        pos, head = random_scene(rng, n)
        scenes.append((pos, head, rng.random(n) < 0.4))
    # a robot under a beacon's drum rim (its top, 0.31 m, is below the drum's 0.40 m), two beacons
    pos = np.array([[0.0, 0.0], [0.63, 0.0], [3.0, 0.5], [-2.0, -1.0], [9.6, 0.0]])
    scenes.append((pos, np.array([0.0, 2.0, 1.0, 4.0, 0.3]), np.array([1, 0, 0, 1, 0], bool)))
    returns = 0
    for pos, head, fixed in scenes:
        kw = dict(noise_std_m=noise, seed=3, fixed=fixed, landmark="beacon")
        full = scan_maps(pos, head, culling=False, **kw)
        fast = scan_maps(pos, head, culling=True, **kw)
        returns += full.sum()
        assert np.array_equal(full, fast)
    assert returns > 1000


def test_beacon_does_not_see_itself_and_others_see_its_drum():
    assert scan_maps([[0, 0]], [0.3], fixed=[True], landmark="beacon", **NOISELESS).sum() == 0
    pos, head = [[0.0, 0.0], [2.5, 0.0]], [0.0, np.pi]  # robot 1 faces the landmark 2.5 m ahead
    beacon = scan_maps(pos, head, fixed=[True, False], landmark="beacon", **NOISELESS)
    robot = scan_maps(pos, head, fixed=[True, False], landmark="robot", **NOISELESS)
    # the landmark's own view of robot 1 does not depend on what the landmark carries
    assert np.array_equal(beacon[0], robot[0])
    # robot 1 sees the drum's near half-circle: returns up to its 0.4 m radius around the landmark,
    # wider than a P3-DX seen end-on (0.38 m across, returns within 0.2 m of the axis)
    ii, jj = np.nonzero(beacon[1])
    x, y = (ii - 50 + 0.5) * 0.1, (jj - 50 + 0.5) * 0.1
    r = np.hypot(x - 2.5, y)
    assert np.all(r < 0.4 + 0.1) and np.abs(y).max() > 0.3
    ii, jj = np.nonzero(robot[1])
    assert np.abs((jj - 50 + 0.5) * 0.1).max() < 0.3


def test_in_map_by_hand():
    from bulletform.occupancy import in_map

    pts = np.array([[4.95, 4.95], [5.05, 0.0], [-5.0, -5.0], [6.0, 0.0], [0.0, 6.0]])
    got = in_map(
        pts, np.array([[0.0, 0.0], [0.0, 0.0], [10.0, 0.0]]), np.array([0.0, np.pi / 4, 0.0])
    )
    # heading 0: the square [-5, 5) x [-5, 5); at 45 deg, (6, 0) is at body (4.24, -4.24) and
    # (5.05, 0) at (3.57, -3.57), inside, while (4.95, 4.95) is at (7.0, 0), outside; for the
    # robot at (10, 0), (6, 0) is at body (-4, 0) and (5.05, 0) at (-4.95, 0)
    np.testing.assert_array_equal(
        got,
        [
            [True, False, True, False, False],
            [False, True, False, True, True],
            [False, True, False, True, False],
        ],
    )


def test_in_map_with_a_margin_keeps_points_that_far_inside(rng):
    """By hand: with margin d a point counts when its body offset is in [-5 + d, 5 - d) on both
    axes; so a margin only removes points, and a point it keeps stays inside when moved by
    up to d along the robot's axes."""
    from bulletform.occupancy import in_map

    pts = rng.uniform(-7, 7, (400, 2))
    robots, heads = rng.uniform(-1, 1, (3, 2)), rng.uniform(-np.pi, np.pi, 3)
    d = 0.3
    got = in_map(pts, robots, heads, margin=d)
    for n, ((x, y), th) in enumerate(zip(robots, heads, strict=True)):
        bx = np.cos(th) * (pts[:, 0] - x) + np.sin(th) * (pts[:, 1] - y)
        by = -np.sin(th) * (pts[:, 0] - x) + np.cos(th) * (pts[:, 1] - y)
        ok = (bx - d >= -5) & (bx + d < 5) & (by - d >= -5) & (by + d < 5)
        np.testing.assert_array_equal(got[n], ok)
    assert not (got & ~in_map(pts, robots, heads)).any()
    assert got.any() and (in_map(pts, robots, heads) & ~got).any()


def test_blind_robots_by_hand():
    from bulletform.occupancy import blind_robots

    # robot 0 at the origin sees robot 1 at (4.9, 4.9) and, heading 0, robot 1 sees it; robot 2
    # at (0, -5.5) heading 0 has robot 0 at body (0, 5.5) and robot 1 at (4.9, 10.4), outside
    # its square, and is outside theirs; turned 45 deg it has robot 0 at body (3.89, 3.89).
    # Robot 1 turned 45 deg has robot 0 at body (-6.93, 0): blind, though robot 0 sees it.
    pos = np.array([[0.0, 0.0], [4.9, 4.9], [0.0, -5.5]])
    q = np.pi / 4
    for head, blind in (((0, 0, 0), [2]), ((0, 0, q), []), ((0, q, q), [1]), ((0, q, 0), [1, 2])):
        got = blind_robots(pos, np.array(head, dtype=float), np.zeros(3, bool))
        np.testing.assert_array_equal(got, blind)
    # a landmark in view counts as another robot; a landmark is never reported however alone
    lm = np.array([False, False, True])
    for landmark, blind in (([3.0, 0.0], [1]), ([-30.0, 0.0], [0, 1])):
        pos = np.array([[0.0, 0.0], [20.0, 0.0], landmark])
        np.testing.assert_array_equal(blind_robots(pos, np.zeros(3), lm), blind)


def inside_outer_shape(boxes, points, tol=-1e-9):
    """``bool (M,)``: world ``points (M, 3)`` inside some robot's outer link shape (by hand;
    ``tol < 0``: strictly inside, so a point on a surface is outside)."""
    inside = np.zeros(len(points), bool)
    for k in range(len(boxes.centres)):
        q = (points - boxes.centres[k]) @ boxes.rotations[k]  # base frame
        for shape in boxes.outer:
            if shape is None:
                continue
            kind, centre, par = shape
            r = q - np.asarray(centre)
            if kind == "box":
                inside |= np.all(np.abs(r) <= np.asarray(par) + tol, axis=1)
            elif kind == "sphere":
                inside |= np.linalg.norm(r, axis=1) <= par + tol
            else:
                axis, radius, half, _ = par
                radial = np.hypot(*[r[:, a] for a in range(3) if a != axis])
                inside |= (radial <= radius + tol) & (np.abs(r[:, axis]) <= half + tol)
    return inside


def inside_shape(shape, q, tol=1e-12):
    """Whether base-frame point ``q (3,)`` lies in a ``sim.link_shapes`` shape (by hand)."""
    kind, centre, par = shape
    r = np.asarray(q) - np.asarray(centre)
    if kind == "box":
        return bool(np.all(np.abs(r) <= np.asarray(par) + tol))
    if kind == "sphere":
        return bool(np.linalg.norm(r) <= par + tol)
    axis, radius, half, _ = par
    radial = np.hypot(*[r[a] for a in range(3) if a != axis])
    return bool(radial <= radius + tol and abs(r[axis]) <= half + tol)


@pytest.mark.slow
@pytest.mark.parametrize("landmark", ["robot", "beacon"])
def test_every_robot_return_lies_inside_its_links_culling_box(landmark, rng):
    """The property culling rests on, checked on the full scan: each ray that hits a robot hits it
    at a point inside the box of the link it hit and inside that link's outer shape (wheels
    turned, robots driven for 2 s)."""
    import pybullet as p

    hits = 0
    for n in (4, 9):
        pos, head = random_scene(rng, n)
        pos *= 0.5  # crowd them: returns at short and long range
        world = World(landmark_body=landmark)
        try:
            world.build(pos, head, rng.random(n) < 0.3)
            for _ in range(40):
                world.set_wheel_speeds(rng.uniform(-0.8, 0.8, (n, 2)))
                world.step()
            pos, head = world.poses()
            lidar = Lidar(LidarConfig(culling=False, noise_std_m=0.0))
            a, b = lidar.endpoints(pos, head, *lidar.segments(pos, head))
            boxes = world.body_boxes()
            index = {body: k for k, body in enumerate(world.robots)}
            lo = np.broadcast_to(boxes.part_lo, (n, *boxes.part_lo.shape[-2:]))
            hi = np.broadcast_to(boxes.part_hi, (n, *boxes.part_hi.shape[-2:]))
            for k in range(0, len(a), MAX_RAYS_PER_BATCH):
                batch = slice(k, k + MAX_RAYS_PER_BATCH)
                for body, link, _, xyz, _ in p.rayTestBatch(
                    a[batch], b[batch], physicsClientId=world.client
                ):
                    if body < 0 or body == world.ground:
                        continue
                    j = index[body]
                    q = boxes.rotations[j].T @ (np.array(xyz) - boxes.centres[j])
                    assert np.all(lo[j, link + 1] <= q) and np.all(q <= hi[j, link + 1]), (j, link)
                    if boxes.outer[link + 1] is not None:
                        assert inside_shape(boxes.outer[link + 1], q), (j, link, q)
                    hits += 1
        finally:
            world.close()
    assert hits > 2000


@pytest.mark.slow
@pytest.mark.parametrize("noise,dropout", [(0.0, 0.0), (0.03, 0.0), (0.03, 0.3)])
def test_height_filter_trim_casts_fewer_rays_and_keeps_the_full_scan(noise, dropout, rng):
    """Downward rays that can only meet a robot below ``ground_filter_m`` (its wheels' feet, at
    1-2 m), and rays that dropout removes, are not cast; the points stay the full scan's."""
    pos = np.array([[0.0, 0.0], [1.2, 0.1], [-0.3, 1.6], [2.6, -1.1], [-1.4, -1.0]])
    scenes = [(pos, np.array([0.3, 2.0, -1.0, 0.5, 4.0]))]
    scenes += [random_scene(rng, 9) for _ in range(3)]
    trimmed = 0
    for pos, head in scenes:
        world = World()
        try:
            world.build(pos, head, np.zeros(len(pos), bool))
            p, h = world.poses()
            points = {}
            for culling in (False, True):
                lidar = Lidar(LidarConfig(noise_std_m=noise, dropout=dropout, culling=culling))
                pts, owner = lidar.returns(
                    world.client, p, h, np.random.default_rng(5), world.ground, world.body_boxes()
                )
                order = np.lexsort((*pts.T, owner))
                points[culling] = (pts[order], owner[order])
            assert np.array_equal(points[True][1], points[False][1])
            np.testing.assert_allclose(points[True][0], points[False][0], atol=1e-9)
            # by hand: a noiseless ray of elevation el ends where it sinks below the filter height
            lidar = Lidar(LidarConfig(noise_std_m=0.0))
            # unless that point lies inside a link: then where the ray leaves it
            boxes = world.body_boxes()
            owner, ray, s0, s1, entry, links = lidar.segments_with_entry(p, h, boxes)
            o2, r2, _, e2 = lidar.trim_to_kept(owner, ray, s0, s1, entry, links)
            el = lidar.elevations[r2 // lidar.n_azimuth]
            with np.errstate(divide="ignore"):
                limit = np.where(
                    el < 0,
                    (lidar.config.height_m - lidar.config.ground_filter_m) / np.sin(-el),
                    np.inf,
                )
            at_limit = e2 <= limit + 1e-12
            assert at_limit.mean() > 0.9
            # (at range_m a ray ends where the full scan's does)
            end_points = lidar.endpoints(p, h, o2, r2, e2, e2)[1]
            in_range = e2 < lidar.config.range_m - 1e-9
            assert not inside_outer_shape(boxes, end_points[in_range]).any()
            moved = ~at_limit
            # a moved end lies beyond the limit point, which is inside a link
            limit_points = lidar.endpoints(p, h, o2[moved], r2[moved], e2[moved], limit[moved])[1]
            assert inside_outer_shape(boxes, limit_points, tol=1e-9).all()
            assert np.all(
                lidar.config.height_m + np.sin(el[at_limit]) * e2[at_limit]
                >= lidar.config.ground_filter_m - 1e-9
            )
            trimmed += len(ray) - len(r2)
        finally:
            world.close()
    assert trimmed > 100


def driven_world(rng, n, landmark="robot", tilt=False):
    """A crowded team driven with random wheel speeds for 2 s (wheels turned), optionally with
    two robots tilted and lifted (then one physics step, so that their links follow)."""
    import pybullet as p

    pos, head = random_scene(rng, n)
    world = World(landmark_body=landmark)
    world.build(pos * 0.5, head, rng.random(n) < 0.3)
    for _ in range(40):
        world.set_wheel_speeds(rng.uniform(-0.8, 0.8, (n, 2)))
        world.step()
    if tilt:
        for body in world.robots[:2]:
            xyz, _ = p.getBasePositionAndOrientation(body, physicsClientId=world.client)
            rpy = rng.uniform(-0.4, 0.4, 3)
            p.resetBasePositionAndOrientation(
                body,
                [xyz[0], xyz[1], 0.2],
                p.getQuaternionFromEuler(rpy),
                physicsClientId=world.client,
            )
        p.stepSimulation(physicsClientId=world.client)  # links follow their reset base
    return world


@pytest.mark.parametrize("landmark,tilt", [("robot", False), ("beacon", False), ("robot", True)])
def test_rays_through_an_inner_shape_hit_between_entry_and_inner_entry(landmark, tilt, rng):
    """The property redundant-ray skipping rests on, checked against the full scan's own rays:
    a ray that enters an inner shape (``sure_m``) before its segment ends hits a robot at a range
    in ``[entry_m, sure_m]``."""
    import pybullet as p

    checked = 0
    for n in (4, 9):
        world = driven_world(rng, n, landmark, tilt)
        try:
            pos, head = world.poses()
            lidar = Lidar(LidarConfig(noise_std_m=0.0))
            owner, ray, s0, s1, entry, sure, _ = lidar.segments_with_bounds(
                pos, head, world.body_boxes()
            )
            sure_hit = sure < s1
            owner, ray, entry, sure = (
                owner[sure_hit],
                ray[sure_hit],
                entry[sure_hit],
                sure[sure_hit],
            )
            # the same rays as the full scan casts them: from min_range_m to range_m
            start, end = lidar._start[ray], lidar._end[ray]
            a, b = lidar.endpoints(pos, head, owner, ray, start, end)
            for k in range(0, len(a), MAX_RAYS_PER_BATCH):
                batch = slice(k, k + MAX_RAYS_PER_BATCH)
                res = p.rayTestBatch(a[batch], b[batch], physicsClientId=world.client)
                body = np.array([r[0] for r in res])
                r_m = start[batch] + np.array([r[2] for r in res]) * (end[batch] - start[batch])
                assert np.all((body >= 0) & (body != world.ground))
                assert np.all(r_m >= entry[batch] - 1e-9) and np.all(r_m <= sure[batch] + 1e-9)
            checked += len(a)
        finally:
            world.close()
    assert checked > 1000


@pytest.mark.slow
@pytest.mark.parametrize("noise,dropout", [(0.0, 0.0), (0.03, 0.0), (0.03, 0.3)])
def test_redundant_rays_are_skipped_and_maps_equal_the_full_scan(noise, dropout, rng):
    """Skipping rays whose return can only mark marked cells leaves every map equal to the full
    scan's (and to culling without skipping, and to skipping that casts one ray per cell a sure
    hit marks), and casts fewer rays than the culled segments."""
    segments = cast = 0
    for k in range(4):
        world = driven_world(rng, 9, tilt=k == 3)
        try:
            pos, head = world.poses()
            maps, counts = {}, {}
            for name, cfg in (
                ("full", dict(culling=False)),
                ("culled", dict(skip_redundant=False)),
                ("skip", dict(skip_redundant=True)),
                ("check", dict(skip_redundant=True, check_known=True)),
            ):
                lidar = Lidar(LidarConfig(noise_std_m=noise, dropout=dropout, **cfg))
                maps[name] = lidar.occupancy_maps(
                    world.client,
                    pos,
                    head,
                    np.random.default_rng(k),
                    world.ground,
                    world.body_boxes(),
                )
                counts[name] = dict(lidar.last_counts)
            assert maps["full"].sum() > 100
            assert np.array_equal(maps["skip"], maps["full"])
            assert np.array_equal(maps["check"], maps["full"])
            assert np.array_equal(maps["culled"], maps["full"])
            skip, check = counts["skip"], counts["check"]
            # the check casts one ray per cell a sure hit marks, and none of them missed
            assert check["missed_cells"] == 0 and check["representatives"] > 0
            assert skip["pass1"] == check["pass1"] - check["representatives"]
            segments += skip["segments"]
            cast += skip["pass1"] + skip["pass2"]
        finally:
            world.close()
    assert cast < 0.6 * segments


def test_clear_of_links_by_hand():
    """Ends inside a link's stretch move to its exit, through overlapping stretches; ends on a
    surface or outside every stretch stay."""
    from bulletform.sim.lidar import clear_of_links

    links = (
        np.array([0, 0, 1, 1, 2]),
        np.array([1.0, 1.8, 3.0, 5.0, 0.5]),
        np.array([2.0, 2.5, 4.0, 6.0, 0.7]),
    )
    end = np.array([1.5, 3.5, 0.7, 9.0])
    np.testing.assert_array_equal(clear_of_links(end, links), [2.5, 4.0, 0.7, 9.0])
    np.testing.assert_array_equal(end, [1.5, 3.5, 0.7, 9.0])  # not modified in place
    empty = (np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0))
    np.testing.assert_array_equal(clear_of_links(end, empty), end)


@pytest.mark.parametrize(
    "cfg",
    [dict(skip_redundant=False), dict(skip_redundant=True), dict(check_known=True)],
)
def test_no_cast_ray_ends_inside_a_link(cfg, rng, monkeypatch):
    """Bullet misses a convex shape now and then when a ray ends inside it, so neither the
    height-filter trim nor redundant-ray skipping may end a cast ray inside a robot's link
    (checked by hand against the outer shapes, on driven and tilted teams)."""
    cast_ends = []
    original = Lidar._cast

    def recording(self, client, starts, ends):
        # keep the ends short of range_m (there a ray ends where the full scan's does)
        d = (ends - starts) / np.linalg.norm(ends - starts, axis=1, keepdims=True)
        start_m = self.config.min_range_m / np.sqrt(1 - d[:, 2] ** 2)
        range_m = np.linalg.norm(ends - starts, axis=1) + start_m
        cast_ends.append(ends[range_m < self.config.range_m - 1e-9])
        return original(self, client, starts, ends)

    monkeypatch.setattr(Lidar, "_cast", recording)
    for k in range(3):
        world = driven_world(rng, 9, tilt=k == 2)
        try:
            pos, head = world.poses()
            boxes = world.body_boxes()
            lidar = Lidar(LidarConfig(**cfg))
            cast_ends.clear()
            lidar.occupancy_maps(
                world.client, pos, head, np.random.default_rng(k), world.ground, boxes
            )
            ends = np.concatenate(cast_ends)
            assert len(ends) > 250
            assert not inside_outer_shape(boxes, ends).any()
        finally:
            world.close()


def com_shifted_urdf(tmp_path, body, dx):
    """A copy of ``BODY_URDFS[body]`` with the base's centre of mass ``dx`` m ahead of the axle."""
    src = BODY_URDFS[body]
    text = src.read_text()
    com = re.compile(r'<origin xyz="[^"]*" rpy="0 0 0"/>(\n      <mass value="9.0"/>)')
    assert len(com.findall(text)) == 1
    text = com.sub(rf'<origin xyz="{dx} 0 0" rpy="0 0 0"/>\1', text)
    text = text.replace('filename="meshes/', f'filename="{src.parent / "meshes"}/')
    out = tmp_path / f"{body}_com{dx}.urdf"
    out.write_text(text)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("noise", [0.0, 0.03])
def test_culling_equals_full_scan_with_the_centre_of_mass_elsewhere(
    noise, rng, tmp_path, monkeypatch
):
    """pybullet reports a base pose at its centre of mass: with it 10 cm behind the axle instead
    of the shipped 5 cm (robots and beacons alike) the link shapes move with it, the maps stay
    those of the full scan, and ``poses()`` still gives the axle centres the robots were placed
    at."""
    for body in ("robot", "beacon"):
        monkeypatch.setitem(BODY_URDFS, body, com_shifted_urdf(tmp_path, body, -0.1))
    scenes = [(*random_scene(rng, n), None, "robot") for n in (5, 9, 12)]
    scenes.append(
        (np.array([[0.0, 0.0], [0.62, 0.0], [0.0, 0.63]]), np.array([0.0, 1.0, 2.0]), None, "robot")
    )
    pos, head = random_scene(rng, 7)
    scenes.append((pos, head, np.arange(7) >= 5, "beacon"))
    returns = 0
    for pos, head, fixed, landmark in scenes:
        kw = dict(noise_std_m=noise, seed=3, fixed=fixed, landmark=landmark)
        full = scan_maps(pos, head, culling=False, **kw)
        assert np.array_equal(full, scan_maps(pos, head, culling=True, **kw))
        returns += full.sum()
    assert returns > 1000
    world = World()
    try:
        world.build(pos, head, np.zeros(len(pos), bool))
        assert np.allclose(world.com_offsets, [-0.1, 0.0, 0.0], atol=1e-9)
        assert np.abs(world.poses()[0] - pos).max() < 0.005
    finally:
        world.close()


def test_bodies_with_different_centres_of_mass_are_refused(tmp_path, monkeypatch):
    """The culling shares one set of link shapes: robots and beacons must agree on the offset."""
    monkeypatch.setitem(BODY_URDFS, "robot", com_shifted_urdf(tmp_path, "robot", 0.0))
    world = World(landmark_body="beacon")
    try:
        world.build(np.array([[0.0, 0.0], [2.0, 0.0]]), np.zeros(2), np.array([False, True]))
        with pytest.raises(ValueError, match="centre of mass"):
            world.body_boxes()
    finally:
        world.close()


@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_scan_of_a_world_gives_body_frame_returns_whose_maps_are_the_fast_paths(noise):
    """The public face: ``scan(world)`` is the returns (each robot's, in its body frame, on the
    other robots' bodies), ``Scan.maps()`` their maps, equal to ``maps(world)``'s skipping path."""
    rng = np.random.default_rng(4)
    grid = np.array([[x, y] for x in (-2.0, 0.0, 2.0) for y in (-1.0, 1.0)])
    pos = grid + rng.uniform(-0.3, 0.3, (6, 2))  # robots 1.4 m apart at least
    head = rng.uniform(-np.pi, np.pi, 6)
    world = World()
    try:
        world.build(pos, head, np.zeros(6, bool))
        lidar = Lidar(LidarConfig(noise_std_m=noise))
        scan = lidar.scan(world, np.random.default_rng(1))
        maps = lidar.maps(world, np.random.default_rng(1))
        p, h = world.poses()
    finally:
        world.close()
    assert scan.num_robots == 6 and len(scan.points) == len(scan.owner) > 0
    assert np.array_equal(scan.maps(), maps) and maps.sum() > 0
    # each return, taken to the world frame by hand, lies near some other robot's axis
    c, s = np.cos(h[scan.owner]), np.sin(h[scan.owner])
    x, y = scan.points[:, 0], scan.points[:, 1]
    world_xy = p[scan.owner] + np.column_stack([c * x - s * y, s * x + c * y])
    dist = np.linalg.norm(world_xy[:, None] - p[None], axis=2)
    dist[np.arange(len(dist)), scan.owner] = np.inf  # never itself
    assert dist.min(axis=1).max() < 0.45 + 4 * noise
