import numpy as np
import pytest

pytest.importorskip("pettingzoo")
from pettingzoo.test import parallel_api_test  # noqa: E402

from bulletform.envs.pettingzoo_env import FormationParallelEnv  # noqa: E402


@pytest.mark.parametrize("task", ["triangulation", "line"])
def test_parallel_api(task):
    env = FormationParallelEnv(task, lidar={"azimuth_resolution_deg": 4.0}, max_steps=20)
    try:
        parallel_api_test(env, num_cycles=10)
    finally:
        env.close()


def test_each_agent_gets_its_share_of_the_impairment_observation_and_info():
    from bulletform.envs.pettingzoo_env import FormationParallelEnv

    env = FormationParallelEnv(
        "triangulation", 4, observe=False,
        impairments={"packet_loss": 0.3, "stops": [{"robot": 1, "at_s": 0.0}]},
    )  # fmt: skip
    try:
        env.reset(seed=0)
        obs, rewards, _, _, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        ages = np.stack([obs[f"robot_{i}"]["message_age_row"] for i in range(4)])
        assert env.observation_space("robot_0")["message_age_row"].contains(ages[0])
        held = env.env._layers.channel.held  # [receiver, sender]: the step of the message it holds
        assert np.array_equal(ages, np.where(held >= 0, 1 - held, -1))  # rows are receivers
        assert [infos[f"robot_{i}"]["stopped"] for i in range(4)] == [False, True, False, False]
        assert all(infos[a]["formation_error"] == -rewards[a] > 0 for a in env.agents)
        pos, head = env.env.unwrapped.world.poses()  # the true poses, read from pybullet
        for i in range(4):
            np.testing.assert_array_equal(infos[f"robot_{i}"]["position"], pos[i])
            assert infos[f"robot_{i}"]["heading"] == head[i]
        obs, infos = env.reset(seed=0, options={"impairments": {}})
        assert "message_age_row" not in obs["robot_0"]
    finally:
        env.close()
