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


def test_each_agent_gets_its_share_of_the_impairment_info():
    from bulletform.envs.pettingzoo_env import FormationParallelEnv

    env = FormationParallelEnv(
        "triangulation", 4, observe=False,
        impairments={"packet_loss": 0.3, "stops": [{"robot": 1, "at_s": 0.0}]},
    )  # fmt: skip
    try:
        env.reset(seed=0)
        _, _, _, _, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        ages = np.stack([infos[f"robot_{i}"]["message_age_row"] for i in range(4)])
        held = env.env._channel.held  # [receiver, sender]: the step of the message it holds
        assert np.array_equal(ages, np.where(held >= 0, 1 - held, -1))  # rows are receivers
        assert [infos[f"robot_{i}"]["stopped"] for i in range(4)] == [False, True, False, False]
        _, infos = env.reset(seed=0, options={"impairments": {}})
        assert "message_age_row" not in infos["robot_0"]
    finally:
        env.close()
