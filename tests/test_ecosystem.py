"""The envs under Gymnasium's own runners: vector envs (sync and async), RecordEpisodeStatistics,
FlattenObservation; ``info["edges"]`` still reads as the ``(E, 2)`` array it was."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import bulletform  # noqa: F401  (registers the envs)
from bulletform.envs.observation import EdgeList
from bulletform.graph import gabriel_edges


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_runs_reset_and_ten_steps(mode):
    envs = gym.make_vec(
        "bulletform/Formation-v0", num_envs=2, vectorization_mode=mode, num_robots=5
    )
    try:
        obs, info = envs.reset(seed=[3, 4])
        assert obs["occupancy"].shape == (2, 5, 100, 100) and obs["gso"].shape == (2, 5, 5)
        for _ in range(10):
            obs, reward, term, trunc, info = envs.step(info["expert_action"])
        assert reward.shape == (2,) and not term.any()
        assert info["positions"].shape == (2, 5, 2)
        for k in range(2):  # each env's edges: its own Gabriel graph, E edges as counted
            edges = np.asarray(info["edges"][k])
            assert len(edges) == info["num_edges"][k]
            assert np.array_equal(edges, gabriel_edges(info["positions"][k]))
            gso = obs["gso"][k]
            assert np.array_equal(np.argwhere(np.triu(gso) > 0), edges)
    finally:
        envs.close()


def test_edges_read_like_the_array_they_were():
    env = gym.make("bulletform/Formation-v0", num_robots=6)
    try:
        _, info = env.reset(seed=1)
        e = info["edges"]
        want = gabriel_edges(info["positions"])
        assert isinstance(e, EdgeList) and not isinstance(e, np.ndarray)
        assert e.shape == want.shape and len(e) == len(want) == info["num_edges"]
        assert np.array_equal(e[:, 0], want[:, 0]) and np.array_equal(np.asarray(e), want)
        assert [tuple(r) for r in e] == [tuple(r) for r in want]
        assert e == want and not e == want[:-1] and e.astype(np.int32).dtype == np.int32
    finally:
        env.close()


def test_record_episode_statistics_and_flatten_observation():
    env = gym.make("bulletform/Formation-v0", num_robots=4, max_episode_steps=6)
    env = gym.wrappers.RecordEpisodeStatistics(gym.wrappers.FlattenObservation(env))
    try:
        obs, info = env.reset(seed=0)
        assert obs.shape == (4 * 100 * 100 + 4 * 4,)
        total, trunc = 0.0, False
        while not trunc:
            obs, r, term, trunc, info = env.step(info["expert_action"])
            total += r
        assert info["episode"]["l"] == 6
        assert info["episode"]["r"] == pytest.approx(total, rel=1e-5)
    finally:
        env.close()
