"""The per-robot reward option (bulletform.rewards), against geometry worked by hand."""

import gymnasium as gym
import numpy as np
import pytest

import bulletform  # noqa: F401
from bulletform.envs.pettingzoo_env import FormationParallelEnv
from bulletform.rewards import CONTACT_M, in_contact, robot_rewards
from bulletform.tasks import Triangulation

S5 = np.sqrt(5.0)


def test_robot_errors_by_hand():
    """(0, 0), (2, 0), (1, 2): an acute triangle, all three edges Gabriel; 0-1 at d* = 2 m, the
    two others √5 m long, each √5 − 2 m off."""
    task = Triangulation(3)
    p = np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 2.0]])
    off = (S5 - 2) / 2  # one edge's error over d*
    np.testing.assert_allclose(task.robot_errors(p), [off / 2, off / 2, off])
    # the team's error is the mean over edges, the robots' the mean over each one's edges
    assert task.formation_error(p) == pytest.approx(2 * off / 3)


def test_contact_and_penalty():
    p = np.array([[0.0, 0.0], [CONTACT_M - 0.01, 0.0], [5.0, 5.0], [5.0, 7.0]])
    assert in_contact(p).tolist() == [True, True, False, False]
    present = np.array([True, False, True, True])
    assert in_contact(p, present).tolist() == [False, False, False, False]
    task = Triangulation(4)
    r = robot_rewards(task, p, None, np.zeros(4, bool))
    np.testing.assert_allclose(r, -task.robot_errors(p) - [1, 1, 0, 0], rtol=1e-6)
    assert r.dtype == np.float32
    r = robot_rewards(task, p, None, np.zeros(4, bool), present)
    assert r[1] == 0.0  # out of the team


def test_env_reward_robot_gives_each_robot_its_own():
    env = gym.make("bulletform/Formation-v0", num_robots=5, observe=False, reward="robot")
    _, info = env.reset(seed=3)
    _, reward, *_, info = env.step(np.zeros((5, 2)))
    assert reward == pytest.approx(-info["formation_error"])  # the scalar stays the team's
    task = Triangulation(5)
    want = -task.robot_errors(info["positions"], np.asarray(info["edges"]))
    want -= in_contact(info["positions"])
    np.testing.assert_allclose(info["robot_reward"], want, rtol=1e-6)
    env.close()
    with pytest.raises(ValueError, match="reward"):
        gym.make("bulletform/Formation-v0", reward="each")
    env = gym.make("bulletform/Formation-v0", num_robots=5, observe=False)
    assert "robot_reward" not in env.reset(seed=0)[1]
    env.close()


def test_landmarks_get_nothing_and_pettingzoo_hands_out_own_rewards():
    agents = FormationParallelEnv("line", observe=False, reward="robot")
    _, infos = agents.reset(seed=0)
    _, rewards, *_ = agents.step({a: np.zeros(2) for a in agents.agents})
    own = agents.env._observe()[1]["robot_reward"]
    assert own[agents.env.landmark_mask].tolist() == [0.0, 0.0]
    for a, i in zip(agents.possible_agents, agents.mobile, strict=True):
        assert rewards[a] == pytest.approx(float(own[i]))
    assert len(set(rewards.values())) > 1  # not one team number
    agents.close()
