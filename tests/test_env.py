import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import bulletform  # noqa: F401  (registers the envs)
from bulletform.envs import CircleFormationEnv, FormationEnv, LineFormationEnv

FAST_LIDAR = {"azimuth_resolution_deg": 2.0}


@pytest.mark.parametrize(
    "env_id",
    ["bulletform/Formation-v0", "bulletform/LineFormation-v0", "bulletform/CircleFormation-v0"],
)
def test_check_env_with_warnings_as_errors(env_id):
    env = gym.make(env_id, lidar=FAST_LIDAR).unwrapped
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(env, skip_render_check=True)
    finally:
        env.close()


def test_same_seed_same_everything():
    a = FormationEnv(num_robots=5, lidar=FAST_LIDAR)
    b = FormationEnv(num_robots=5, lidar=FAST_LIDAR)
    try:
        oa, ia = a.reset(seed=7)
        ob, ib = b.reset(seed=7)
        rng = np.random.default_rng(0)
        for _ in range(50):
            act = rng.uniform(-1, 1, (5, 2)).astype(np.float32)
            oa, ra, _, _, ia = a.step(act)
            ob, rb, _, _, ib = b.step(act)
            assert np.array_equal(oa["occupancy"], ob["occupancy"]) and np.array_equal(
                oa["gso"], ob["gso"]
            )
            assert ra == rb
            for k in ia:
                assert np.array_equal(np.asarray(ia[k]), np.asarray(ib[k])), k
    finally:
        a.close()
        b.close()


def test_shapes_info_and_landmarks():
    env = LineFormationEnv(lidar=FAST_LIDAR)
    try:
        obs, info = env.reset(seed=0)
        assert obs["occupancy"].shape == (7, 100, 100) and obs["occupancy"].dtype == np.uint8
        assert info["landmark_mask"].tolist() == [False] * 5 + [True] * 2
        np.testing.assert_allclose(info["positions"][5:], [[-7, 0], [7, 0]], atol=1e-3)
        for _ in range(10):
            obs, r, term, trunc, info = env.step(np.ones((7, 2), np.float32))
        np.testing.assert_allclose(info["positions"][5:], [[-7, 0], [7, 0]], atol=1e-3)
        assert r == -info["formation_error"] and not term and not trunc
        assert set(info) >= {
            "positions",
            "headings",
            "expert_action",
            "formation_error",
            "time",
            "landmark_mask",
        }
        assert info["time"] == pytest.approx(0.5)
    finally:
        env.close()


def test_reset_options_and_render():
    env = FormationEnv(num_robots=3, render_mode="rgb_array", render_size=64, lidar=FAST_LIDAR)
    try:
        pos = np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 1.7]])
        _, info = env.reset(seed=1, options={"positions": pos, "headings": np.zeros(3)})
        np.testing.assert_allclose(info["positions"], pos, atol=2e-3)
        img = env.render()
        assert img.shape == (64, 64, 3) and img.dtype == np.uint8
    finally:
        env.close()


def test_bad_inputs():
    with pytest.raises(ValueError):
        FormationEnv(num_robots=1)
    with pytest.raises(ValueError):
        FormationEnv(num_robots=2.5)
    with pytest.raises(TypeError):
        gym.make("bulletform/Formation-v0", bogus=3)
    env = FormationEnv(num_robots=3, lidar=FAST_LIDAR)
    try:
        for bad in (
            {"positions": np.zeros((2, 2))},
            {"positions": [[0, 0], [np.nan, 1], [3, 3]]},
            {"positions": [[0, 0], [0.1, 0], [3, 3]]},
            {"headings": [0, 1]},
        ):
            with pytest.raises(ValueError):
                env.reset(options=bad)
        env.reset(seed=0)
        _, _, _, _, info = env.step(np.zeros((3, 2)))
        for bad in (np.zeros((2, 2)), np.full((3, 2), np.nan), np.full((3, 2), np.inf)):
            with pytest.raises(ValueError):
                env.step(bad)
        # a rejected call leaves the episode intact
        _, _, _, _, info2 = env.step(np.full((3, 2), 5.0))  # clipped, not rejected
        assert info2["time"] == pytest.approx(info["time"] + env.dt)
    finally:
        env.close()
        env.close()


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(2, 7),
    seed=st.integers(0, 2**16),
    actions=st.lists(st.floats(-3, 3, allow_nan=False), min_size=14, max_size=14),
)
def test_random_starts_and_actions_keep_invariants(n, seed, actions):
    env = FormationEnv(num_robots=n, lidar=FAST_LIDAR)
    try:
        obs, info = env.reset(seed=seed)
        act = np.resize(np.array(actions, np.float32), (n, 2))
        for _ in range(3):
            obs, _, _, _, info = env.step(act)
            s = obs["gso"]
            assert (
                np.array_equal(s, s.T)
                and np.all(np.diag(s) == 0)
                and set(np.unique(s)) <= {0.0, 1.0}
            )
            assert set(np.unique(obs["occupancy"])) <= {0, 1}
            assert np.all(np.isfinite(info["positions"]))
            assert np.all(np.abs(info["expert_action"]) <= 1.0 + 1e-6)
    finally:
        env.close()


def test_circle_env_builds():
    env = CircleFormationEnv(lidar=FAST_LIDAR)
    try:
        _, info = env.reset(seed=0)
        assert info["landmark_mask"].tolist() == [False] * 6 + [True]
    finally:
        env.close()


def test_beacon_landmark_changes_what_lidar_sees_not_the_physics():
    with pytest.raises(ValueError, match="landmark_body"):
        CircleFormationEnv(landmark_body="tree")
    runs = {}
    for body in ("robot", "beacon"):
        env = CircleFormationEnv(lidar=FAST_LIDAR, landmark_body=body)
        try:
            obs, info = env.reset(seed=4)
            maps = [obs["occupancy"].copy()]
            for _ in range(30):  # 1.5 s of the expert
                obs, _, _, _, info = env.step(info["expert_action"])
            runs[body] = (maps[0], info["positions"].copy())
        finally:
            env.close()
    # the drum sits above the robots (0.40 m > their 0.31 m tops): same trajectories ...
    np.testing.assert_array_equal(runs["robot"][1], runs["beacon"][1])
    # ... but the mobile robots that see the landmark see more of it
    assert runs["beacon"][0][:6].sum() > runs["robot"][0][:6].sum()


@pytest.mark.parametrize("env_id", ["bulletform/Formation-v0", "bulletform/LineFormation-v0"])
def test_reflected_world_gives_mirrored_maps_and_expert(env_id):
    """Reflecting the world (y -> -y, heading -> -heading) mirrors every robot's map left-right
    (cell column j -> 99 - j) and swaps its expert wheel speeds: sensing and expert are symmetric,
    so a learned left/right bias cannot come from them. Tolerances: the physics settling after a
    reset is symmetric only to its rounding (positions agree to ~3e-5 m, headings to ~1.2e-4 rad
    with 20 solver iterations), which moves a return across a cell edge now and then (2-5 of
    ~400 cells in 9-robot scenes)."""
    kw = {"num_robots": 7} if env_id.endswith("/Formation-v0") else {}
    envs = [gym.make(env_id, lidar={"noise_std_m": 0.0}, **kw).unwrapped for _ in range(2)]
    try:
        _, info = envs[0].reset(seed=3)
        pos, head = info["positions"], info["headings"]
        o1, i1 = envs[0].reset(options={"positions": pos, "headings": head})
        o2, i2 = envs[1].reset(options={"positions": pos * [1.0, -1.0], "headings": -head})
        np.testing.assert_allclose(i2["positions"], i1["positions"] * [1.0, -1.0], atol=1e-4)
        dh = np.angle(np.exp(1j * (i2["headings"] + i1["headings"])))  # wrapped to (-pi, pi]
        np.testing.assert_allclose(dh, 0.0, atol=3e-4)
        assert np.array_equal(i1["edges"], i2["edges"])
        m1, m2 = o1["occupancy"], o2["occupancy"]
        assert m1.sum() > 100 and not np.array_equal(m1, m1[:, :, ::-1])  # a non-trivial scene
        assert (m1[:, :, ::-1] != m2).sum() <= 0.02 * m1.sum()
        np.testing.assert_allclose(i2["expert_action"], i1["expert_action"][:, ::-1], atol=1e-3)
        assert np.abs(i1["expert_action"]).max() > 0.1
    finally:
        for e in envs:
            e.close()


@pytest.mark.parametrize("env_id", ["bulletform/Formation-v0", "bulletform/LineFormation-v0"])
def test_start_of_a_seed_is_where_reset_places_the_team(env_id):
    """``start_of(seed)`` draws what ``reset(seed=seed)`` builds; the robots then settle on their
    wheels by under a millimetre, and the start searches rely on that bound."""
    env = gym.make(env_id, observe=False).unwrapped
    try:
        for seed in range(5):
            pos, head = env.start_of(seed)
            _, info = env.reset(seed=seed)
            assert np.abs(info["positions"] - pos).max() < 1e-3
            assert np.abs(np.angle(np.exp(1j * (info["headings"] - head)))).max() < 1e-3
            assert not np.allclose(env.start_of(seed + 1)[0], pos)
    finally:
        env.close()


def test_observe_both_gives_each_robots_returns_and_the_same_maps():
    """``observe="both"``: the maps are bit-identical to ``observe=True``'s under range noise and
    dropout, and each return lies on its ring's cone (elevation -15 + 2 ring deg, by hand)
    within the sensor's 10 m, in the sensor frame (z from the optical centre)."""
    lidar = {"noise_std_m": 0.05, "dropout": 0.2}
    envs = [FormationEnv(num_robots=6, lidar=lidar, observe=o) for o in (True, "both")]
    try:
        assert "points" not in envs[0].observation_space.spaces
        obs = [e.reset(seed=3)[0] for e in envs]
        act = np.tile([0.3, 0.5], (6, 1)).astype(np.float32)
        for _ in range(4):
            np.testing.assert_array_equal(obs[0]["occupancy"], obs[1]["occupancy"])
            pts, count = obs[1]["points"], obs[1]["point_count"]
            assert envs[1].observation_space.contains(obs[1])
            assert count.sum() > 100 and pts.shape == (6, 16 * 900, 4)
            for i in range(6):
                mine, rest = pts[i, : count[i]], pts[i, count[i] :]
                assert not rest.any()
                ring = mine[:, 3]
                assert np.array_equal(ring, np.round(ring)) and 0 <= ring.min() <= ring.max() <= 15
                el = np.degrees(np.arctan2(mine[:, 2], np.hypot(mine[:, 0], mine[:, 1])))
                np.testing.assert_allclose(el, -15 + 2 * ring, atol=1e-3)
                assert np.linalg.norm(mine[:, :3], axis=1).max() < 10.3
            obs = [e.step(act)[0] for e in envs]
    finally:
        for e in envs:
            e.close()
    with pytest.raises(ValueError, match="observe"):
        FormationEnv(num_robots=3, observe="points")


def test_start_disc_keeps_the_density_of_20_robots_in_5_m():
    from bulletform.envs.starts import start_radius_for

    assert start_radius_for(5) == 5.0 and start_radius_for(20) == 5.0
    assert start_radius_for(50) == pytest.approx(5.0 * np.sqrt(2.5))  # N / R² as at 20 in 5 m
    env = FormationEnv(num_robots=50, observe=False)
    try:
        _, info = env.reset(seed=3)
        r = np.linalg.norm(info["positions"], axis=1)
        assert env.start_radius == pytest.approx(7.9057, abs=1e-4) and r.max() <= 7.9057
        assert r.max() > 5.0  # the disc is used, not the paper's 5 m
        d = np.linalg.norm(info["positions"][:, None] - info["positions"][None], axis=-1)
        assert (d + 10 * np.eye(50)).min() >= 0.65 - 1e-3  # read back from pybullet: mm
    finally:
        env.close()


def test_start_that_cannot_be_placed_names_n_radius_and_spacing():
    from bulletform.envs.starts import sample_start

    rng = np.random.default_rng(0)
    # beyond the packing bound ((2 R + s) / s)² = 268: refused before any draw
    with pytest.raises(ValueError, match=r"N = 300 .*0.65 m apart.*radius 5.0 m"):
        sample_start(rng, 300, 5.0, 0.65)
    # within the bound but not placeable by random draws: refused after max_tries, no endless loop
    with pytest.raises(ValueError, match=r"N = 200 .*radius 5.0 m.*1000 tries"):
        sample_start(rng, 200, 5.0, 0.65, max_tries=1000)


def test_expert_keyword_picks_the_triangulation_teacher():
    from bulletform.experts import LatticeExpert, TriangulationExpert

    for kwargs, kind in (({}, LatticeExpert), ({"expert": "paper"}, TriangulationExpert)):
        env = FormationEnv(num_robots=4, observe=False, **kwargs)
        try:
            assert type(env.expert) is kind
        finally:
            env.close()
    with pytest.raises(ValueError, match="expert must be one of"):
        FormationEnv(num_robots=4, expert="eq7")


def test_start_sampler_draws_as_a_plain_rejection_loop():
    """The vectorised sampler takes the same draws as the plain loop (so starts up to N = 20,
    and every report's, are unchanged): one (r, angle) pair per candidate, kept if it is at
    least min_sep from every robot placed so far and from the fixed ones."""
    from bulletform.envs.starts import sample_start

    def plain(rng, num, radius, min_sep, fixed):
        placed, out = [np.asarray(q, dtype=float) for q in fixed], []
        while len(out) < num:
            r, a = radius * np.sqrt(rng.random()), 2 * np.pi * rng.random()
            q = np.array([r * np.cos(a), r * np.sin(a)])
            if all(np.linalg.norm(q - x) >= min_sep for x in placed):
                placed.append(q)
                out.append(q)
        return np.array(out)

    for n, fixed in ((5, []), (20, []), (5, [[-7.0, 0.0], [7.0, 0.0]]), (6, [[0.0, 0.0]])):
        for seed in range(25):
            got = sample_start(np.random.default_rng(seed), n, 5.0, 0.65, np.array(fixed))
            want = plain(np.random.default_rng(seed), n, 5.0, 0.65, fixed)
            np.testing.assert_array_equal(got, want)
