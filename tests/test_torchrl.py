"""bulletform.marl.make_torchrl_env: TorchRL's PettingZoo wrapper around the PettingZoo view,
checked step for step against that view on the same seed."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

from bulletform.envs.pettingzoo_env import FormationParallelEnv  # noqa: E402
from bulletform.marl.torchrl_env import GROUP, make_torchrl_env  # noqa: E402


def test_the_torchrl_env_is_the_pettingzoo_view():
    env = make_torchrl_env("triangulation", num_robots=5, observe=True)
    pz = FormationParallelEnv("triangulation", num_robots=5, observe=True)
    spec = env.observation_spec[GROUP, "observation"]
    assert spec["occupancy"].shape == (5, 100, 100) and spec["gso_row"].shape == (5, 5)
    assert env.full_action_spec[GROUP, "action"].shape == (5, 2)
    td = env.reset(seed=3)  # passed to the PettingZoo view's reset
    obs, _ = pz.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(3):
        got = td[GROUP, "observation"]
        for k, a in enumerate(pz.agents):
            np.testing.assert_array_equal(got["occupancy"][k].numpy(), obs[a]["occupancy"])
            np.testing.assert_array_equal(got["gso_row"][k].numpy(), obs[a]["gso_row"])
        action = rng.uniform(-1, 1, (5, 2)).astype(np.float32)
        td[GROUP, "action"] = torch.from_numpy(action)
        td = env.step(td)
        obs, rewards, *_ = pz.step({a: action[k] for k, a in enumerate(pz.agents)})
        reward = td["next", GROUP, "reward"].numpy().ravel()
        np.testing.assert_allclose(reward, [rewards[a] for a in pz.agents], rtol=1e-6)
        td = td["next"]
    env.close()
    pz.close()


def test_k_worlds_in_one_process_and_own_rewards():
    env = make_torchrl_env("triangulation", num_robots=4, num_envs=2, observe=False, reward="robot")
    env.set_seed(0)  # world k takes its own seed from TorchRL
    td = env.reset()
    assert td[GROUP, "observation", "occupancy"].shape == (2, 4, 100, 100)
    where = td[GROUP, "info", "position"]  # (2, 4, 2): two worlds, two starts
    assert where.shape == (2, 4, 2) and not torch.equal(where[0], where[1])
    td = env.rand_step(td)
    reward = td["next", GROUP, "reward"]
    assert reward.shape == (2, 4, 1)
    assert len(set(reward[0].ravel().tolist())) > 1  # each robot its own
    env.close()
    with pytest.raises(ValueError, match="num_envs"):
        make_torchrl_env(num_envs=0)
