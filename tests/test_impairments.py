"""Impairments: named errors, faults by hand, and an env that is today's when they are off."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import bulletform  # noqa: F401  (registers the env ids)
from bulletform.impairments import (
    Channel,
    Impairments,
    ImpairmentState,
    RobotStop,
    actuate,
    spurious_maps,
    stopped,
)
from bulletform.sim.lidar import LidarConfig
from tests.test_lidar import NOISELESS, scan_maps


@pytest.mark.parametrize(
    "bad, field",
    [
        ({"spurious_rate": 1.5}, "spurious_rate"),
        ({"spurious_rate": -0.1}, "spurious_rate"),
        ({"wheel_noise_std_mps": -0.01}, "wheel_noise_std_mps"),
        ({"wheel_bias_std_mps": "big"}, "wheel_bias_std_mps"),
        ({"map_latency_steps": -1}, "map_latency_steps"),
        ({"map_latency_steps": 1.5}, "map_latency_steps"),
        ({"dead_rings": [16]}, "dead_rings"),
        ({"dead_rings": "all"}, "dead_rings"),
        ({"stops": [{"robot": 5, "at_s": 1.0}]}, "robot 5 out of range"),
        ({"stops": [{"robot": 1, "at_s": 90.0}]}, "outside the episode"),
        ({"stops": [{"robot": 1}]}, r"stops\[0\]"),
        ({"lidar_sigma": 0.1}, "unknown impairment"),
    ],
)
def test_bad_impairments_name_the_field(bad, field):
    with pytest.raises(ValueError, match=field):
        Impairments.from_any(bad, num_robots=5, duration_s=60.0)


def test_off_means_nothing_and_dicts_round_trip():
    assert not Impairments.from_any(None).active and not Impairments.from_any({}).active
    imp = Impairments.from_any({"dead_rings": [0, 3], "stops": [{"robot": 2, "at_s": 30}]})
    assert imp.active and imp.stops == (RobotStop(2, 30.0),)
    assert Impairments.from_any(imp.to_dict()) == imp


def test_actuation_adds_bias_and_noise_and_stops_robots_by_hand():
    imp = Impairments(wheel_noise_std_mps=0.1, stops=(RobotStop(1, 2.0),))
    cmd = np.full((3, 2), 0.5)
    bias = np.array([[0.01, -0.02], [0.0, 0.0], [0.03, 0.0]])
    before = actuate(cmd, bias, Impairments(stops=imp.stops), np.random.default_rng(0), 1.99)
    assert np.array_equal(before, cmd + bias)  # no noise asked, none drawn; robot 1 not yet stopped
    after = actuate(cmd, bias, imp, np.random.default_rng(0), 2.0)
    assert np.array_equal(after[1], [0.0, 0.0]) and stopped(imp, 3, 2.0).tolist() == [0, 1, 0]
    noise = np.random.default_rng(0).normal(0.0, 0.1, (3, 2))  # the same stream, by hand
    np.testing.assert_allclose(after[[0, 2]], (cmd + bias + noise)[[0, 2]])
    many = actuate(np.zeros((20000, 2)), 0.0, imp, np.random.default_rng(1), 0.0)
    assert abs(many.std() - 0.1) < 0.003 and abs(many.mean()) < 0.003


def test_wheel_biases_are_drawn_once_per_episode_with_their_spread():
    state = ImpairmentState(Impairments(wheel_bias_std_mps=0.05), np.random.default_rng(2), 4000)
    assert abs(state.bias_mps.std() - 0.05) < 0.002
    w1 = state.wheels(np.zeros((4000, 2)), 0.0)
    assert np.array_equal(w1, state.wheels(np.zeros((4000, 2)), 5.0))  # constant: no noise


def test_map_latency_hands_out_the_map_k_steps_old():
    state = ImpairmentState(Impairments(map_latency_steps=2), np.random.default_rng(0), 1)
    maps = [np.full((1, 2, 2), k, np.uint8) for k in range(6)]
    got = [int(state.delayed(m)[0, 0, 0]) for m in maps]
    assert got == [0, 0, 0, 1, 2, 3]  # the first map stands for the two before it


def test_spurious_returns_fall_uniformly_along_the_ray():
    """One horizontal ray along +x from 0.3 m to 10 m, rate 1: the hit is uniform in range, so
    it lies in the 5 m half-width map with probability 4.7 / 9.7, in row floor(r / 0.1) + 50."""
    n = 20000
    maps = spurious_maps(
        np.random.default_rng(0),
        n,
        1.0,
        np.array([[1.0, 0.0, 0.0]]),
        np.array([0.3]),
        np.array([10.0]),
        0.5,
        0.05,
    )
    marked = maps.reshape(n, -1).sum(1)
    assert set(marked.tolist()) <= {0, 1}
    assert abs(marked.mean() - 4.7 / 9.7) < 0.015
    rows = np.nonzero(maps)[1]
    assert rows.min() == 53 and rows.max() == 99 and np.all(np.nonzero(maps)[2] == 50)
    counts = np.bincount(rows - 53)  # 47 rows of 10 cm: uniform
    assert counts[1:-1].min() > 0.7 * counts.mean() and counts.max() < 1.3 * counts.mean()
    low = spurious_maps(  # a ray pointing down, hitting only below the ground filter
        np.random.default_rng(0),
        10,
        1.0,
        np.array([[0.0, 0.0, -1.0]]),
        np.array([0.6]),
        np.array([0.9]),
        0.5,
        0.05,
    )
    assert low.sum() == 0


def test_dead_rings_remove_exactly_their_rays():
    """Maps with rings A dead OR maps with the other rings dead = the full scan (each ray is in
    one of the two groups, and a map is the OR of its rays' cells)."""
    pos = [[0, 0], [1.5, 0.3], [-1.0, 1.2], [0.4, -2.0]]
    head = [0.3, 2.0, -1.0, 0.5]
    full = scan_maps(pos, head, **NOISELESS)
    a = scan_maps(pos, head, dead_rings=tuple(range(0, 16, 2)), **NOISELESS)
    b = scan_maps(pos, head, dead_rings=tuple(range(1, 16, 2)), **NOISELESS)
    assert full.sum() > 50 and 0 < a.sum() < full.sum() and 0 < b.sum() < full.sum()
    assert np.array_equal(a | b, full)
    assert scan_maps(pos, head, dead_rings=tuple(range(16)), **NOISELESS).sum() == 0
    with pytest.raises(ValueError, match="dead_rings"):
        LidarConfig(dead_rings=(16,))


def _rollout(steps=12, seed=3, last_obs=False, **kw):
    env = gym.make("bulletform/Formation-v0", num_robots=4, **kw).unwrapped
    try:
        obs, info = env.reset(seed=seed)
        out = [(obs["occupancy"].copy(), info["positions"].copy())]
        for _ in range(steps):
            obs, _, _, _, info = env.step(np.tile([0.4, 0.6], (4, 1)))
            out.append((obs["occupancy"].copy(), info["positions"].copy()))
        if last_obs:
            return out, info, obs, env.observation_space
        return out, info
    finally:
        env.close()


@pytest.mark.slow
def test_env_off_is_todays_and_latency_delays_the_very_same_maps():
    clean, _ = _rollout()
    off, _ = _rollout(impairments={})
    late, _ = _rollout(impairments={"map_latency_steps": 2})
    # the default LIDAR's own σ and dropout given again, bursts with no loss: nothing changes
    # (the robustness protocol runs such points as its clean one)
    same, _ = _rollout(
        impairments={"lidar_noise_std_m": 0.03, "ray_dropout": 0.0, "packet_loss_burst_steps": 5}
    )
    for (m0, p0), (m1, p1), (_, p2), (m3, p3) in zip(clean, off, late, same, strict=True):
        assert np.array_equal(m0, m1) and np.array_equal(p0, p1) and np.array_equal(p0, p2)
        assert np.array_equal(m0, m3) and np.array_equal(p0, p3)
    for k, (m, _) in enumerate(late):  # the clean map of step k - 2 (the first one before that)
        assert np.array_equal(m, clean[max(k - 2, 0)][0])
    assert any(not np.array_equal(clean[k][0], clean[k - 2][0]) for k in range(2, 13))


@pytest.mark.slow
def test_env_faults_replay_with_the_seed_and_a_stopped_robot_stays():
    imp = {"wheel_noise_std_mps": 0.05, "stops": [{"robot": 2, "at_s": 0.2}]}
    a, info = _rollout(steps=20, impairments=imp)
    b, _ = _rollout(steps=20, impairments=imp)
    clean, _ = _rollout(steps=20)
    assert all(np.array_equal(x[1], y[1]) for x, y in zip(a, b, strict=True))  # replayed
    assert not np.allclose(a[-1][1][0], clean[-1][1][0])  # the noise moved robot 0
    assert info["stopped"].tolist() == [False, False, True, False]
    moved_after = np.linalg.norm(a[-1][1][2] - a[10][1][2])  # 0.5 s after the stop onwards
    moved_before = np.linalg.norm(clean[-1][1][2] - clean[10][1][2])
    assert moved_after < 0.02 < moved_before


# ---- communication ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad, field",
    [
        ({"packet_loss": 1.0}, "packet_loss"),
        ({"packet_loss": -0.2}, "packet_loss"),
        ({"packet_loss": 0.3, "packet_loss_burst_steps": 0.5}, "packet_loss_burst_steps"),
        ({"packet_loss": 0.8, "packet_loss_burst_steps": 2}, "packet_loss_burst_steps"),
        ({"message_latency_steps": -1}, "message_latency_steps"),
        ({"message_latency_steps": 30}, "message_latency_steps must not exceed"),
    ],
)
def test_bad_communication_impairments_name_the_field(bad, field):
    with pytest.raises(ValueError, match=field):
        Impairments.from_any(bad)


def test_channel_by_hand_latency_new_links_and_dropped_messages():
    imp = Impairments(message_latency_steps=2, message_max_age_steps=4)
    ch = Channel(imp, np.random.default_rng(0), 3)
    e01, e12 = np.array([[0, 1]]), np.array([[0, 1], [1, 2]])
    ages = [
        ch.step(t, e01 if t < 3 else e12 if t < 5 else np.zeros((0, 2), int)) for t in range(11)
    ]
    assert (ages[0] == -1).all() and (ages[1] == -1).all()  # nothing has arrived yet
    assert ages[2][0, 1] == ages[2][1, 0] == 2 and ages[2][1, 2] == -1
    assert ages[4][1, 2] == -1 and ages[5][1, 2] == ages[5][2, 1] == 2  # link 1-2 from step 3
    # the last messages were sent at step 4 (arriving at 6): held, ageing, dropped after 4 steps
    assert [a[0, 1] for a in ages[6:]] == [2, 3, 4, -1, -1]
    assert (ages[10] == -1).all() and all(np.diag(a).max() == -1 for a in ages)


def test_independent_losses_hit_their_rate():
    ch = Channel(Impairments(packet_loss=0.3), np.random.default_rng(1), 6)
    edges = np.array([[i, j] for i in range(6) for j in range(i + 1, 6)])
    fresh = np.mean([(ch.step(t, edges) == 0)[~np.eye(6, dtype=bool)].mean() for t in range(3000)])
    assert abs(fresh - 0.7) < 0.01  # a message of this step arrived on 70 % of the links


def _loss_runs(lost: np.ndarray) -> list[int]:
    runs, k = [], 0
    for v in lost:
        if v:
            k += 1
        elif k:
            runs.append(k)
            k = 0
    return runs


@pytest.mark.parametrize("burst", [0.0, 5.0])
def test_gilbert_elliott_keeps_the_mean_loss_and_makes_bursts_of_the_stated_length(burst):
    ch = Channel(
        Impairments(packet_loss=0.3, packet_loss_burst_steps=burst), np.random.default_rng(2), 4
    )
    lost = np.array([ch.lost()[0, 1] for _ in range(40000)])
    runs = _loss_runs(lost)
    assert abs(lost.mean() - 0.3) < 0.015
    expected = burst if burst else 1 / (1 - 0.3)  # independent: geometric runs, mean 1 / (1 - p)
    assert abs(np.mean(runs) - expected) < 0.05 * expected


def _toy_policy(aggregation, fast):
    from bulletform.policy.model import FormationPolicy, PolicyConfig
    from bulletform.policy.runtime import Policy

    torch.manual_seed(0)
    model = FormationPolicy(PolicyConfig(aggregation=aggregation))
    with torch.no_grad():  # an untrained network barely listens to its neighbours: make it
        model.gnn.lin.weight[:, model.config.features :] *= 30.0
        model.encoder.blocks[0][0].weight *= 5.0
    return Policy(model, fast=fast)


def _toy_obs(rng, n=5):
    gso = np.zeros((n, n), np.float32)
    for i in range(n):
        for j in range(i + 1, n):
            if rng.random() < 0.5 or j == i + 1:
                gso[i, j] = gso[j, i] = 1.0
    return {"occupancy": (rng.random((n, 100, 100)) < 0.01).astype(np.uint8), "gso": gso}


@pytest.mark.parametrize("aggregation", ["add", "mean"])
@pytest.mark.parametrize("fast", [False, True])
def test_fresh_messages_on_every_link_act_as_the_plain_gnn(aggregation, fast, rng):
    policy = _toy_policy(aggregation, fast)
    for _ in range(3):
        obs = _toy_obs(rng)
        age = np.where(obs["gso"] > 0.5, 0, -1)
        np.testing.assert_allclose(
            policy.act(obs, message_age=age), policy.act(obs), rtol=1e-5, atol=1e-5
        )
        np.testing.assert_array_equal(  # the ages as the env hands them out: in the observation
            policy.act({**obs, "message_age": age}), policy.act(obs, message_age=age)
        )


@pytest.mark.parametrize("aggregation", ["add", "mean"])
def test_batched_and_decentralised_agree_under_the_same_lost_and_late_messages(aggregation, rng):
    """Ages drawn by a lossy, late, bursty channel over a changing graph; the team's gather and
    scatter equals each robot's own mailbox, step by step."""
    imp = Impairments(packet_loss=0.4, packet_loss_burst_steps=3, message_latency_steps=2)
    ch = Channel(imp, np.random.default_rng(5), 5)
    batched, robots = _toy_policy(aggregation, False), _toy_policy(aggregation, False)
    differ = 0
    for t in range(12):
        obs = _toy_obs(rng)
        i, j = np.nonzero(np.triu(obs["gso"]))
        age = ch.step(t, np.stack([i, j], 1))
        a = batched.act(obs, message_age=age)
        b = robots.act(obs, decentralized=True, message_age=age)
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
        differ += not np.allclose(a, batched.act(obs), atol=1e-3)
    assert differ >= 8  # the impairment mattered at most steps
    with pytest.raises(ValueError, match="reset"):  # 12 steps kept at most... after a reset
        batched.reset(max_age=20)
        batched.act(obs, message_age=np.where(obs["gso"] > 0.5, 3, -1))


@pytest.mark.slow
def test_env_reports_message_ages_and_links_leave_the_world_alone():
    clean, _ = _rollout(steps=10)
    lossy, info, obs, space = _rollout(
        steps=10, last_obs=True, impairments={"packet_loss": 0.5, "message_latency_steps": 1}
    )
    assert all(
        np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1])
        for x, y in zip(clean, lossy, strict=True)
    )
    age = obs["message_age"]  # in the observation, where a policy reads it
    assert age.shape == (4, 4) and age.min() >= -1 and np.diag(age).max() == -1
    assert space["message_age"].contains(age) and "message_age" not in info
    _, _, obs, space = _rollout(steps=1, last_obs=True)
    assert "message_age" not in obs and "message_age" not in space.spaces


def test_evaluate_names_a_bad_impairment_before_running(capsys):
    from bulletform.cli.evaluate import main

    for bad, field in (('{"packet_loss": 2}', "packet_loss"), ("{oops", "not JSON")):
        assert main(["--policy", "triangulation", "--trials", "1", "--impairments", bad]) == 2
        assert field in capsys.readouterr().err


@pytest.mark.slow
def test_impairment_lidar_noise_and_dropout_are_the_lidars_own():
    a, _ = _rollout(steps=3, impairments={"lidar_noise_std_m": 0.1, "ray_dropout": 0.2})
    b, _ = _rollout(steps=3, lidar={"noise_std_m": 0.1, "dropout": 0.2})
    clean, _ = _rollout(steps=3)
    assert all(np.array_equal(x[0], y[0]) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x[0], y[0]) for x, y in zip(a, clean, strict=True))
    for bad in ({"lidar_noise_std_m": -0.1}, {"ray_dropout": 1.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            Impairments.from_any(bad)


# ---- robots removed and joining ---------------------------------------------------------
@pytest.mark.parametrize(
    "bad, match",
    [
        ({"removals": [{"robot": 1, "at_s": 1.0}], "stops": [{"robot": 1, "at_s": 2.0}]}, "once"),
        (
            {
                "removals": [{"robot": k, "at_s": 1.0} for k in range(2)],
                "joins": [{"robot": 2, "at_s": 1.0}],
            },
            "fewer than 2",
        ),  # fmt: skip
        ({"joins": [{"robot": 9, "at_s": 1.0}]}, "robot 9 out of range"),
        ({"removals": [{"robot": 0}]}, r"removals\[0\]"),
    ],
)
def test_bad_robot_events_are_named(bad, match):
    with pytest.raises(ValueError, match=match):
        Impairments.from_any(bad, num_robots=4)


def test_a_joining_robot_appears_beyond_the_team():
    from bulletform.impairments import join_position

    rng = np.random.default_rng(0)
    pos = rng.uniform(-3, 3, (8, 2))
    mask = np.ones(8, bool)
    mask[5] = False  # the one joining: its old position does not count
    for _ in range(50):
        xy, heading = join_position(pos, mask, 2.0, rng)
        assert np.linalg.norm(pos[mask] - xy, axis=1).min() >= 2.0 - 1e-9
        assert 0 <= heading < 2 * np.pi


@pytest.mark.slow
def test_removed_robots_leave_the_graph_and_the_error_and_joiners_enter_it():
    from bulletform.envs.formation import FormationEnv
    from bulletform.tasks import Triangulation

    imp = {"removals": [{"robot": 2, "at_s": 0.5}], "joins": [{"robot": 4, "at_s": 1.0}]}
    env = FormationEnv(num_robots=5, lidar={"noise_std_m": 0.0}, impairments=imp)
    try:
        obs, info = env.reset(seed=11)
        seen = []
        for _ in range(30):
            before = info["positions"].copy()
            obs, _, _, _, info = env.step(info["expert_action"])
            seen.append((info["time"], info["present"].copy(), obs, info, before))
    finally:
        env.close()
    by_hand = Triangulation(5).formation_error  # the present robots' error, independently
    for t, here, o, i, _ in seen:
        want = [True, True, t < 0.5 + 1e-9, True, t > 1.0 + 1e-9]
        assert here.tolist() == want, t
        gone = np.flatnonzero(~here)
        assert o["gso"][gone].sum() == 0 and o["gso"][:, gone].sum() == 0
        assert np.all(i["expert_action"][gone] == 0)
        assert all(k not in e for e in i["edges"].tolist() for k in gone)
        p = i["positions"][here]
        assert i["formation_error"] == pytest.approx(by_hand(p), rel=1e-12)
        assert np.abs(i["positions"][gone]).min() > 1000  # parked far away
    t_join, _, o_join, i_join, before = next(s for s in seen if s[1][4])
    others = np.delete(i_join["positions"], [2, 4], axis=0)
    assert np.linalg.norm(others - i_join["positions"][4], axis=1).min() > 1.9  # at the edge
    assert o_join["gso"][4].sum() >= 1  # it has neighbours at once
    with pytest.raises(ValueError, match="triangulation task only"):
        import gymnasium as gym

        gym.make("bulletform/LineFormation-v0", impairments=imp)


def test_the_episode_record_keeps_the_impairments(tmp_path):
    from bulletform.evaluation.rollout import run_trial
    from bulletform.recording import EpisodeRecord

    imp = {"wheel_noise_std_mps": 0.02, "stops": [{"robot": 0, "at_s": 0.1}]}
    res = run_trial(
        "triangulation", "expert", 3, 0, 0.3, record=True, env_kwargs={"impairments": imp}
    )
    res["record"].save(tmp_path / "r.npz")
    back = EpisodeRecord.load(tmp_path / "r.npz")
    assert Impairments.from_any(json.loads(back.impairments)) == Impairments.from_any(imp)
    assert "recovery_s_10" in res  # a robot event: the recovery time is reported
    clean = run_trial("triangulation", "expert", 3, 0, 0.3, record=True)["record"]
    clean.save(tmp_path / "c.npz")
    assert EpisodeRecord.load(tmp_path / "c.npz").impairments == ""
