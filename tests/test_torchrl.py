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


@pytest.mark.slow
def test_benchmarl_runs_ippo_on_the_triangulation(tmp_path):
    """Two IPPO iterations (200 frames) of BenchMARL on the formation task: the plumbing works,
    the per-robot reward reaches the learner, the frames are counted."""
    pytest.importorskip("benchmarl")
    from benchmarl.algorithms import IppoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import CnnConfig

    from bulletform.marl.benchmarl_task import BulletformTask

    task = BulletformTask.TRIANGULATION.get_task(
        config={"num_robots": 4, "max_steps": 50, "reward": "robot"}
    )
    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_frames, cfg.on_policy_collected_frames_per_batch = 200, 100
    cfg.on_policy_n_envs_per_worker, cfg.on_policy_n_minibatch_iters = 1, 1
    cfg.on_policy_minibatch_size = 50
    cfg.evaluation, cfg.loggers, cfg.create_json, cfg.checkpoint_at_end = False, [], False, False
    cfg.save_folder = str(tmp_path)
    cfg.sampling_device = cfg.train_device = "cpu"
    cnn = CnnConfig.get_from_yaml()  # strided, so the flattened map stays small (32 x 5 x 5)
    cnn.cnn_num_cells, cnn.cnn_kernel_sizes, cnn.cnn_strides = [16, 32, 32], [8, 4, 3], [4, 2, 2]
    cnn.cnn_paddings, cnn.mlp_num_cells = [0, 0, 0], [64]
    exp = Experiment(
        task=task,
        algorithm_config=IppoConfig.get_from_yaml(),
        model_config=cnn,
        critic_model_config=cnn,
        seed=0,
        config=cfg,
    )
    assert exp.group_map == {"robots": ["robot_0", "robot_1", "robot_2", "robot_3"]}
    assert exp.observation_spec["robots", "observation", "occupancy"].shape == (4, 100, 100, 1)
    exp.run()
    assert exp.total_frames == 200
