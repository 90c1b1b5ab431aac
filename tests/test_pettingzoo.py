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
