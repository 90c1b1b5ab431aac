"""Link shapes for culling and redundant-ray skipping, and the compiled ray geometry on them:
intervals by sampling and by hand, inner inside outer inside the link boxes."""

import numpy as np
import pytest

from bulletform.sim.culling_kernel import inner_entries, intervals, shape_table
from bulletform.sim.link_shapes import P3DX_INNER, P3DX_OUTER, SHRINK_M, in_com_frame
from bulletform.sim.world import World, robot_link_bounds


def sampled_interval(origin, d, inside_fn, t_max=5.0, samples=20001):
    """Where densely sampled points along each ray satisfy ``inside_fn`` (brute force)."""
    t = np.linspace(0, t_max, samples)
    q = origin[:, :, None] + d[:, :, None] * t  # (3, rays, samples)
    return t, inside_fn(q)


def random_rays(rng, m=400):
    origin = rng.uniform(-1, 1, (3, m))
    d = rng.normal(size=(3, m))
    d[:, :20] = np.array([[0.0], [0.0], [1.0]])  # parallel to the z axis
    d[:, 20:40] = np.array([[1.0], [0.0], [0.0]])
    return origin, d / np.linalg.norm(d, axis=0)


def check_against_samples(t_in, t_out, t, inside):
    step = t[1] - t[0]
    for k in range(len(t_in)):
        if inside[k].any():
            ts = t[inside[k]]
            assert t_in[k] < t_out[k]
            assert abs(ts.min() - t_in[k]) <= step and abs(ts.max() - t_out[k]) <= step
        else:
            assert not t_in[k] < t_out[k] - 2 * step


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_cylinder_interval_matches_sampling(axis, rng):
    origin, d = random_rays(rng)
    centre, radius, half = np.array([0.1, -0.2, 0.05]), 0.3, 0.25
    t_in, t_out = intervals(("cylinder", centre, (axis, radius, half, 32)), origin, d, 0.0, 5.0)
    u, v = [a for a in range(3) if a != axis]

    def inside(q):
        r2 = (q[u] - centre[u]) ** 2 + (q[v] - centre[v]) ** 2
        return (r2 <= radius**2) & (np.abs(q[axis] - centre[axis]) <= half)

    check_against_samples(t_in, t_out, *sampled_interval(origin, d, inside))


def test_sphere_interval_matches_sampling(rng):
    origin, d = random_rays(rng)
    centre, radius = np.array([0.2, 0.0, -0.1]), 0.35
    t_in, t_out = intervals(("sphere", centre, radius), origin, d, 0.0, 5.0)

    def inside(q):
        return np.sum((q - centre[:, None, None]) ** 2, axis=0) <= radius**2

    check_against_samples(t_in, t_out, *sampled_interval(origin, d, inside))


def test_box_interval_matches_sampling(rng):
    origin, d = random_rays(rng)
    centre, half = np.array([0.0, 0.1, -0.1]), np.array([0.4, 0.2, 0.15])
    t_in, t_out = intervals(("box", centre, half), origin, d, 0.0, 5.0)

    def inside(q):
        return np.all(np.abs(q - centre[:, None, None]) <= half[:, None, None], axis=0)

    check_against_samples(t_in, t_out, *sampled_interval(origin, d, inside))


CYLINDER = ("cylinder", (0.0, 0.0, 0.0), (2, 0.5, 1.0, 32))  # z axis, radius 0.5, 2 m long


def test_cylinder_entry_by_hand():
    # a ray along +x from x = -2 towards a z-axis cylinder of radius 0.5: enters at 1.5 m
    o, d = np.array([[-2.0], [0.0], [0.0]]), np.array([[1.0], [0.0], [0.0]])
    t_in, t_out = intervals(CYLINDER, o, d, 0.0, 10.0)
    assert t_in[0] == pytest.approx(1.5) and t_out[0] == pytest.approx(2.5)
    # offset by 0.3 sideways: chord half-length 0.4
    o2 = np.array([[-2.0], [0.3], [0.0]])
    t_in, t_out = intervals(CYLINDER, o2, d, 0.0, 10.0)
    assert t_in[0] == pytest.approx(1.6) and t_out[0] == pytest.approx(2.4)
    # above the cylinder's top: misses
    o3 = np.array([[-2.0], [0.0], [1.2]])
    t_in, t_out = intervals(CYLINDER, o3, d, 0.0, 10.0)
    assert not t_in[0] < t_out[0]
    # the chassis's inner box, from the front along its mid-height: entered 1 mm behind its face
    o4 = np.array([[-3.0], [0.0], [0.051]])
    e = inner_entries(P3DX_INNER[0], o4, d, 0.0, 10.0)
    assert e[0] == pytest.approx(3.0 - 0.2275 + SHRINK_M)
    # ... but never from a start inside it
    o5 = np.array([[0.0], [0.0], [0.051]])
    assert inner_entries(P3DX_INNER[0], o5, d, 0.0, 10.0)[0] == np.inf


def bounding_half(shape):
    """Centre and half extents of a shape's axis-aligned bounding box."""
    kind, centre, q = shape
    if kind == "box":
        return np.asarray(centre), np.asarray(q)
    if kind == "sphere":
        return np.asarray(centre), np.full(3, q)
    axis, radius, half, _ = q
    h = np.full(3, radius)
    h[axis] = half
    return np.asarray(centre), h


def axle_frame_bounds() -> tuple[np.ndarray, np.ndarray]:
    """:func:`robot_link_bounds` (base frame: centre of mass, 5 cm behind the axle in p3dx.urdf)
    moved to the axle frame of the shape tables, by the offset pybullet reads from the URDF."""
    lo, hi = robot_link_bounds()
    world = World()
    try:
        world.build(np.zeros((1, 2)), np.zeros(1), np.array([True]))
        com = world.com_offsets[0]
    finally:
        world.close()
    assert np.allclose(com, [-0.05, 0.0, 0.0], atol=1e-9)
    return lo + com, hi + com


def test_inner_inside_outer_and_outer_shapes_reach_the_link_boxes(rng):
    """Each inner shape lies inside its outer shape (sampled points), and each outer shape's
    bounding box overlaps its link's culling box (Bullet AABB) on every axis."""
    lo, hi = axle_frame_bounds()
    assert len(P3DX_INNER) == len(P3DX_OUTER) == len(lo) == 5
    for k, (inner, outer) in enumerate(zip(P3DX_INNER, P3DX_OUTER, strict=True)):
        c, h = bounding_half(inner)
        q = c[:, None] + rng.uniform(-1, 1, (3, 4000)) * h[:, None]
        d = np.tile(np.array([[1.0], [0.0], [0.0]]), 4000)
        # a point is inside a shape iff a ray from it along +x is inside at t = 0
        ti, to = intervals(inner, q, d, -1.0, 1.0)
        tj, tk = intervals(outer, q, d, -1.0, 1.0)
        in_inner = (ti <= 0) & (to >= 0)
        assert in_inner.sum() > 1000
        assert np.all((tj[in_inner] <= 0) & (tk[in_inner] >= 0)), k
        c, h = bounding_half(outer)
        assert np.all(c - h < hi[k]) and np.all(c + h > lo[k]), k


def test_inner_shapes_lie_inside_the_link_boxes():
    """Each inner shape's bounding box lies inside its link's culling box (Bullet AABB)."""
    lo, hi = axle_frame_bounds()
    for k, shape in enumerate(P3DX_INNER):
        c, h = bounding_half(shape)
        assert np.all(lo[k] <= c - h) and np.all(c + h <= hi[k]), k


def test_shape_table_by_hand():
    kind, table = shape_table(P3DX_OUTER[:2], 3)  # the chassis box, a wheel, and a missing part
    assert kind.tolist() == [1, 2, 0]
    np.testing.assert_allclose(
        table[0], [0, 0, 0.051, 0.2275 + 0.0015, 0.145 + 0.0015, 0.0885 + 0.0015, 0]
    )
    np.testing.assert_allclose(table[1], [0, 0.1655, 0, 1, 0.0975 + 0.0025, 0.0185 + 0.0025, 0])
    assert not table[2].any()


def test_in_com_frame_by_hand():
    """A base link shape at c seen from a centre of mass at o (both in the link frame) is at c - o."""
    box, wheel = P3DX_OUTER[0], P3DX_OUTER[1]
    moved = in_com_frame((box, None, wheel), (-0.05, 0.0, 0.01))
    assert moved[1] is None
    assert moved[0][0] == "box" and moved[0][2] == box[2]
    assert moved[0][1] == pytest.approx((0.05, 0.0, 0.041))
    assert moved[2][1] == pytest.approx((0.05, 0.1655, -0.01)) and moved[2][2] == wheel[2]
    assert in_com_frame(P3DX_INNER, (0.0, 0.0, 0.0)) == P3DX_INNER  # a centre of mass on the axle
