"""Maps with a heading reference: world-aligned (``map_frame="world"``) and egocentric with a compass mark (``"compass"``)."""

import numpy as np
import pytest

from bulletform.envs import FormationEnv
from bulletform.occupancy import add_compass, to_world_frame


def _one_cell(i, j, n=1, size=100):
    m = np.zeros((n, size, size), dtype=np.uint8)
    m[0, i, j] = 1
    return m


def test_to_world_frame_by_hand():
    # cell [80, 50]: body-frame centre (3.05, 0.05) m, 3 m ahead of the robot
    m = _one_cell(80, 50)
    assert np.array_equal(to_world_frame(m, np.array([0.0])), m)
    # heading +90 deg (facing world +y): world offset (-0.05, 3.05) -> cell [49, 80]
    out = to_world_frame(m, np.array([np.pi / 2]))
    assert list(zip(*np.nonzero(out[0]), strict=True)) == [(49, 80)]
    # heading 180 deg: (-3.05, -0.05) -> [19, 49]
    out = to_world_frame(m, np.array([np.pi]))
    assert list(zip(*np.nonzero(out[0]), strict=True)) == [(19, 49)]
    # heading -45 deg: (3.05, 0.05) turned by -45 deg = (2.192, -2.121) -> [71, 28]
    c = np.cos(-np.pi / 4)
    x, y = c * 3.05 + c * 0.05, -c * 3.05 + c * 0.05
    assert (int(np.floor(x / 0.1)) + 50, int(np.floor(y / 0.1)) + 50) == (71, 28)
    out = to_world_frame(m, np.array([-np.pi / 4]))
    assert list(zip(*np.nonzero(out[0]), strict=True)) == [(71, 28)]


def test_to_world_frame_keeps_robots_apart_and_drops_corners():
    m = np.zeros((2, 100, 100), dtype=np.uint8)
    m[0, 99, 99] = 1  # body-frame corner (4.95, 4.95): 7.0 m away, outside any turned square
    m[1, 80, 50] = 1
    out = to_world_frame(m, np.array([np.pi / 4, 0.0]))
    assert out[0].sum() == 0  # turned by 45 deg it lies at (0, 7.0): off the map
    assert np.array_equal(out[1], m[1])  # robot 1 has its own heading (0)
    assert to_world_frame(np.zeros((3, 100, 100), np.uint8), np.zeros(3)).sum() == 0


@pytest.mark.parametrize("heading", [0.0, 1.0, 2.5, -2.0])
def test_world_frame_map_shows_a_neighbour_where_it_is_whatever_the_heading(heading):
    """Robot 1 stands 3 m east of robot 0. In robot 0's world-aligned map its returns lie around
    (2.85, 0) m (the near side of a P3-DX, radius about 0.25 m) for every heading of robot 0; in
    the egocentric map they turn with it, to R(-heading) (2.85, 0)."""
    pos = np.array([[0.0, 0.0], [3.0, 0.0]])
    centres = {}
    for frame in ("body", "world"):
        env = FormationEnv(num_robots=2, lidar={"noise_std_m": 0.0}, map_frame=frame)
        try:
            obs, info = env.reset(options={"positions": pos, "headings": np.array([heading, 0.3])})
        finally:
            env.close()
        i, j = np.nonzero(obs["occupancy"][0])
        assert len(i) >= 5
        centres[frame] = np.array([(i - 49.5).mean(), (j - 49.5).mean()]) * 0.1
        h = info["headings"][0]
    np.testing.assert_allclose(centres["world"], [2.85, 0.0], atol=0.2)
    c, s = np.cos(h), np.sin(h)
    np.testing.assert_allclose(centres["body"], [c * 2.85, -s * 2.85], atol=0.2)


def test_bad_map_frame():
    with pytest.raises(ValueError, match="map_frame"):
        FormationEnv(num_robots=2, map_frame="north")


def test_compass_mark_by_hand():
    """Heading 0: world +x is straight ahead, so the mark is on the forward edge (rows 98-99)
    around column 49.5; tan(6 deg) * 49.5 = 5.2 cells either side -> columns 45..54. Heading +90
    deg: world +x is to the robot's right (body -y), so the mark is on columns 0-1, rows 45..54.
    The rest of the ring is cleared and the inside is kept."""
    m = np.zeros((2, 100, 100), dtype=np.uint8)
    m[:, 0, 10] = 1  # a LIDAR return in the ring: cleared
    m[:, 80, 50] = 1  # inside: kept
    out = add_compass(m, np.array([0.0, np.pi / 2]))
    assert out[:, 80, 50].tolist() == [1, 1] and out[:, 0, 10].tolist() == [0, 0]
    inside = np.zeros((100, 100), bool)
    inside[2:98, 2:98] = True
    for k, (rows, cols) in enumerate([((98, 99), range(45, 55)), (range(45, 55), (0, 1))]):
        ring = out[k] & ~inside
        want = np.zeros((100, 100), np.uint8)
        want[np.ix_(list(rows), list(cols))] = 1
        assert np.array_equal(ring, want), k
    assert np.array_equal(m[:, 80, 50], [1, 1])  # the input is not changed in place


@pytest.mark.parametrize("heading", [0.3, 2.0, -1.2, 3.1])
def test_compass_mark_points_to_world_east(heading):
    """In a compass map the mark's mean bearing from the centre is world +x's body-frame bearing,
    minus the heading, while a neighbour's returns stay egocentric."""
    pos = np.array([[0.0, 0.0], [3.0, 0.0]])
    env = FormationEnv(num_robots=2, lidar={"noise_std_m": 0.0}, map_frame="compass")
    try:
        obs, info = env.reset(options={"positions": pos, "headings": np.array([heading, 0.3])})
    finally:
        env.close()
    h = info["headings"][0]
    occ = obs["occupancy"][0].astype(bool)
    ring = occ.copy()
    ring[2:98, 2:98] = False
    i, j = np.nonzero(ring)
    assert 15 <= len(i) <= 30
    b = np.angle(np.exp(1j * (np.arctan2(j - 49.5, i - 49.5) + h)))  # bearing minus -h
    assert np.abs(b).max() < np.deg2rad(6.5)
    inner = occ.copy()
    inner[~np.pad(np.ones((96, 96), bool), 2)] = False
    i, j = np.nonzero(inner)
    c, s = np.cos(h), np.sin(h)
    np.testing.assert_allclose(
        np.array([(i - 49.5).mean(), (j - 49.5).mean()]) * 0.1, [c * 2.85, -s * 2.85], atol=0.2
    )
