"""bulletform.marl.make_torchrl_env: TorchRL's PettingZoo wrapper around the PettingZoo view,
checked step for step against that view on the same seed, and the direct TorchRL env checked
against the wrapper: the same specs and the same tensors, key for key."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

from bulletform.envs.pettingzoo_env import FormationParallelEnv  # noqa: E402
from bulletform.marl.torchrl_env import GROUP, make_torchrl_env  # noqa: E402


def test_the_torchrl_env_is_the_pettingzoo_view():
    env = make_torchrl_env("triangulation", num_robots=5, observe=True, wrapper=True)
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


def _same(a, b):
    """Two tensordicts with the same keys, and each entry's dtype, shape and values equal."""
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        x, y = a.get(key), b.get(key)
        assert x.dtype == y.dtype and x.shape == y.shape, key
        assert torch.equal(x, y), key


@pytest.mark.parametrize(
    "kwargs",
    [
        {"num_robots": 5},
        {  # messages age and a robot stops: the observation and info entries they add
            "num_robots": 4,
            "impairments": {"packet_loss": 0.3, "stops": [{"robot": 1, "at_s": 0.0}]},
            "reward": "robot",
        },
    ],
)
def test_the_direct_env_gives_the_wrappers_specs_and_tensors(kwargs):
    direct = make_torchrl_env("triangulation", observe=False, max_steps=4, **kwargs)
    wrapped = make_torchrl_env("triangulation", observe=False, max_steps=4, wrapper=True, **kwargs)
    assert type(direct).__name__ == "FormationTorchRLEnv"
    for spec in ("full_observation_spec", "full_action_spec", "full_reward_spec", "full_done_spec"):
        assert getattr(direct, spec) == getattr(wrapped, spec), spec
    a, b = direct.reset(seed=5), wrapped.reset(seed=5)
    if "impairments" in kwargs:
        assert (GROUP, "observation", "message_age_row") in a.keys(True, True)
        assert (GROUP, "info", "stopped") in a.keys(True, True)
    rng = np.random.default_rng(1)
    m = direct.full_action_spec[GROUP, "action"].shape[0]
    for step in range(6):  # through the truncation at 4 steps and the reset after it
        _same(a, b)
        action = torch.from_numpy(rng.uniform(-1, 1, (m, 2)).astype(np.float32))
        a[GROUP, "action"], b[GROUP, "action"] = action, action.clone()
        a, b = direct.step(a), wrapped.step(b)
        _same(a, b)
        assert bool(a["next", "truncated"]) == (step % 4 == 3)
        a, b = direct.step_mdp(a), wrapped.step_mdp(b)
        if bool(a["done"]):
            a, b = direct.reset(seed=6), wrapped.reset(seed=6)
    # K worlds seeded by TorchRL: the same draws as K wrapped worlds
    one = make_torchrl_env("triangulation", observe=False, num_envs=2, **kwargs)
    two = make_torchrl_env("triangulation", observe=False, num_envs=2, wrapper=True, **kwargs)
    one.set_seed(3)
    two.set_seed(3)
    _same(one.reset(), two.reset())
    for env in (direct, wrapped, one, two):
        env.close()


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
