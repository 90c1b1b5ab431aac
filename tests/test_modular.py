"""The modular baseline: detections by hand and against true poses, eq. (7) on estimates."""

import numpy as np
import pytest

from bulletform.graph import gabriel_edges
from bulletform.modular import (
    CENTRE_OFFSET_M,
    RANGE_OFFSETS,
    ModularController,
    detect_robots,
    local_graph,
    range_offset,
)


def _map(*cells):
    m = np.zeros((100, 100), np.uint8)
    for i, j in cells:
        m[i, j] = 1
    return m


def test_detections_by_hand():
    assert detect_robots(np.zeros((100, 100))).shape == (0, 2)
    # two pieces 2 cells apart (one body) ahead at x = 2.0-2.2 m, and one cell to the left at y = 3 m
    m = _map((70, 50), (72, 50), (50, 80))
    est = detect_robots(m, centre_offset_m=CENTRE_OFFSET_M)
    assert len(est) == 2
    ahead = est[np.argmax(est[:, 0])]
    c = np.array([2.15, 0.05])  # the centroid of the cells' centres; moved along the sight line
    np.testing.assert_allclose(ahead, c * (1 + CENTRE_OFFSET_M / np.linalg.norm(c)), atol=1e-9)
    left = est[np.argmax(est[:, 1])]
    r = np.hypot(0.05, 3.05)
    np.testing.assert_allclose(left, np.array([0.05, 3.05]) * (1 + CENTRE_OFFSET_M / r))
    # the default offset depends on the centroid's range (2.151 m: between the 2.1 and 2.2 m bins)
    by_range = detect_robots(m)
    table = dict((round(r, 1), o) for r, o in RANGE_OFFSETS.tolist())
    d = np.linalg.norm(c)
    want = table[2.1] + (d - 2.1) / 0.1 * (table[2.2] - table[2.1])
    np.testing.assert_allclose(by_range[np.argmax(by_range[:, 0])], c * (1 + want / d), atol=1e-9)
    assert range_offset(0.1) == RANGE_OFFSETS[0, 1] and range_offset(9.0) == RANGE_OFFSETS[-1, 1]
    assert len(detect_robots(_map((70, 50), (73, 51)))) == 1  # 0.32 m apart: one body
    assert len(detect_robots(_map((70, 50), (73, 52)))) == 2  # 0.36 m apart: two
    assert len(detect_robots(_map((70, 50), (74, 50)))) == 2  # 0.4 m apart: two bodies


def test_local_graph_keeps_only_the_robots_own_gabriel_edges():
    tri = np.array([[2.0, 0.0], [1.0, np.sqrt(3)]])  # a unit triangle at d* = 2 with the robot
    far = np.array([[4.0, 0.0]])  # behind (2, 0): not a Gabriel neighbour of the origin
    pts, own, err = local_graph(np.concatenate([tri, far]), 2.0)
    assert sorted(map(tuple, own.tolist())) == [(0, 1), (0, 2)]
    assert err == pytest.approx(0.0, abs=1e-12)
    full = gabriel_edges(pts)
    assert set(map(tuple, own.tolist())) == {tuple(e) for e in full if 0 in e}
    assert local_graph(np.zeros((0, 2)), 2.0)[1].shape == (0, 2)


def test_a_robot_too_close_to_its_neighbours_backs_away():
    ctrl = ModularController()
    ahead = _map((60, 49), (60, 50))  # one robot 1.05 m straight ahead: eq. (7) pushes back
    act = ctrl.act({"occupancy": np.stack([ahead, np.zeros((100, 100), np.uint8)])})
    assert act[0, 0] < 0 and act[0, 1] < 0 and abs(act[0, 0] - act[0, 1]) < 1e-6
    assert np.array_equal(act[1], [0.0, 0.0])  # sees nobody: stays


@pytest.mark.slow
def test_estimates_on_a_clean_lattice_are_within_12_cm():
    """Seven robots on a hexagon of 2 m (the formation the baseline aims for), clean LIDAR: every
    Gabriel neighbour of every robot is detected, within 0.12 m of its true body-frame centre."""
    from bulletform.envs.formation import FormationEnv

    ang = np.arange(6) * np.pi / 3
    pos = np.concatenate([[[0.0, 0.0]], 2.0 * np.stack([np.cos(ang), np.sin(ang)], 1)])
    head = np.random.default_rng(4).uniform(0, 2 * np.pi, 7)
    env = FormationEnv(num_robots=7, lidar={"noise_std_m": 0.0})
    try:
        obs, info = env.reset(options={"positions": pos, "headings": head})
    finally:
        env.close()
    p, h = info["positions"], info["headings"]
    errors = []
    for i, j in np.concatenate([gabriel_edges(p), gabriel_edges(p)[:, ::-1]]):
        c, s = np.cos(h[i]), np.sin(h[i])
        truth = (p[j] - p[i]) @ np.array([[c, -s], [s, c]])
        est = detect_robots(np.asarray(obs["occupancy"][i]))
        errors.append(np.linalg.norm(est - truth, axis=1).min())
    assert len(errors) == 24 and max(errors) < 0.12, np.round(errors, 3)


def test_the_range_offset_removes_most_of_the_radial_bias_at_d_star():
    """One P3-DX 2.0 m away (d*, where a ring lands on its top plate) at 12 random bearings and
    headings, default LIDAR noise: the estimate minus the true centre along the line of sight,
    on average, is several cm with the fixed 0.12 m offset and about a cm with the table."""
    from bulletform.envs.formation import FormationEnv

    rng = np.random.default_rng(11)
    env = FormationEnv(num_robots=2)
    fixed, table = [], []
    try:
        for k in range(12):
            a = rng.uniform(-np.pi, np.pi)
            pos = np.array([[0.0, 0.0], [2.0 * np.cos(a), 2.0 * np.sin(a)]])
            head = np.array([0.0, rng.uniform(0, 2 * np.pi)])
            obs, info = env.reset(seed=k, options={"positions": pos, "headings": head})
            truth = pos[1]  # the observer sits at the origin facing +x: its body frame
            u = truth / 2.0
            for out, offset in ((fixed, CENTRE_OFFSET_M), (table, None)):
                est = detect_robots(np.asarray(obs["occupancy"][0]), offset)
                e = est[np.linalg.norm(est - truth, axis=1).argmin()] - truth
                out.append(e @ u)
    finally:
        env.close()
    assert np.mean(fixed) > 0.03, np.round(fixed, 3)
    assert abs(np.mean(table)) < 0.015, np.round(table, 3)


@pytest.mark.slow
def test_the_modular_baseline_forms_the_triangulation_from_fixed_seeds():
    from bulletform.evaluation.rollout import run_trial

    for seed in (1500, 1501):  # with the range-dependent offset both end near 0.35 % by 25 s
        res = run_trial("triangulation", ModularController(), 5, seed, 25.0)
        assert res["final_error"] < 0.02, (seed, res["final_error"])
