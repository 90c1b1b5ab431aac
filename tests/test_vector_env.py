"""The native vector env (``vectorization_mode="vector_entry_point"``) against K separate envs."""

import gymnasium as gym
import numpy as np
import pytest

import bulletform  # noqa: F401  (registers the envs)
from bulletform.envs import FormationEnv
from bulletform.envs.vector import FormationVectorEnv, WorldError
from bulletform.sim import world as world_module

FAST_LIDAR = {"azimuth_resolution_deg": 2.0}
K, N = 3, 4


def _native(**kw):
    kw = {"num_robots": N, "lidar": FAST_LIDAR, **kw}
    return gym.make_vec(
        "bulletform/Formation-v0", num_envs=K, vectorization_mode="vector_entry_point", **kw
    )


def _separate(**kw):
    return [FormationEnv(num_robots=N, lidar=FAST_LIDAR, **kw) for _ in range(K)]


def _same(a, b, where):
    """``a`` equals ``b`` exactly: arrays value for value, dicts key for key."""
    if isinstance(b, dict):
        assert set(a) >= set(b), (where, set(b) - set(a))
        for key in b:
            _same(a[key], b[key], f"{where}/{key}")
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, where
    if b.dtype == object:
        for x, y in zip(a, b, strict=True):
            _same(x, y, where)
    else:
        assert np.array_equal(a, b), where


def _world(batch, k):
    """World ``k``'s entry of a batched observation (dict of arrays)."""
    return {key: value[k] for key, value in batch.items()}


def _info(infos, k):
    """World ``k``'s entries of a batched info dict (Gymnasium's ``key`` / ``_key`` layout)."""
    return {
        key: v[k] for key, v in infos.items() if not key.startswith("_") and infos[f"_{key}"][k]
    }


def test_steps_equal_separate_envs_with_autoreset():
    """Observations, rewards, flags and infos equal K separate envs seeded ``seed + k``, step
    for step, across a truncation and Gymnasium's next-step autoreset (reward 0, reset obs)."""
    limit = 3
    vec, envs = _native(max_episode_steps=limit), _separate()
    try:
        obs, infos = vec.reset(seed=11)
        last = [env.reset(seed=11 + k) for k, env in enumerate(envs)]
        for k in range(K):
            _same(_world(obs, k), last[k][0], f"reset obs {k}")
            _same(_info(infos, k), last[k][1], f"reset info {k}")
        rng = np.random.default_rng(0)
        steps, ended = [0] * K, [False] * K
        for t in range(2 * limit + 2):
            act = rng.uniform(-1, 1, (K, N, 2)).astype(np.float32)
            obs, rew, term, trunc, infos = vec.step(act)
            for k, env in enumerate(envs):
                if ended[k]:  # the step after an episode's end resets that world, no action
                    o, i = env.reset()
                    r, te, tr, steps[k] = 0.0, False, False, 0
                else:
                    o, r, te, tr, i = env.step(act[k])
                    steps[k] += 1
                    tr = tr or steps[k] >= limit
                ended[k] = te or tr
                _same(_world(obs, k), o, f"step {t} obs {k}")
                _same(_info(infos, k), i, f"step {t} info {k}")
                assert (rew[k], term[k], trunc[k]) == (r, te, tr), (t, k)
        assert trunc.dtype == np.bool_ and rew.shape == (K,)
    finally:
        vec.close()
        for env in envs:
            env.close()


@pytest.mark.parametrize("num_envs", [0, -2, 1.5, True, "4"])
def test_bad_num_envs_refused_before_any_world(num_envs, monkeypatch):
    built = []
    monkeypatch.setattr(world_module.p, "connect", lambda *a, **k: built.append(1) or -1)
    with pytest.raises(ValueError, match="num_envs must be an integer >= 1"):
        FormationVectorEnv(FormationEnv, num_envs)
    assert built == []


def test_unknown_keyword_refused_before_any_world(monkeypatch):
    built = []
    monkeypatch.setattr(world_module.p, "connect", lambda *a, **k: built.append(1) or -1)
    with pytest.raises(TypeError, match=r"unknown keyword\(s\) \['num_robot'\].*num_robots"):
        FormationVectorEnv(FormationEnv, 2, num_robot=5)
    with pytest.raises(ValueError, match="autoreset_mode"):
        FormationVectorEnv(FormationEnv, 2, autoreset_mode="SameStep")
    assert built == []


def test_bad_action_refused_before_any_world_steps():
    vec = _native()
    try:
        vec.reset(seed=0)
        before = [env.world.poses()[0].copy() for env in vec.unwrapped.envs]
        act = np.zeros((K, N, 2), np.float32)
        act[2, 0, 0] = np.nan
        with pytest.raises(ValueError, match=r"actions\[2\]: action contains NaN"):
            vec.step(act)
        with pytest.raises(ValueError, match="actions must have shape"):
            vec.step(np.zeros((K, N + 1, 2)))
        for env, pos in zip(vec.unwrapped.envs, before, strict=True):
            assert np.array_equal(env.world.poses()[0], pos)
    finally:
        vec.close()


def test_world_that_raises_is_named_and_others_are_intact():
    """World 1 raises mid-step: the error names it, worlds 0 and 2 have stepped as separate
    envs would, and the next step resets world 1 and goes on."""
    vec, envs = _native(), _separate()
    try:
        vec.reset(seed=5)
        for k, env in enumerate(envs):
            env.reset(seed=5 + k)
        inner = vec.unwrapped.envs[1]
        real_step = inner.step

        def broken(action):
            raise RuntimeError("motor driver fault")

        inner.step = broken
        act = np.full((K, N, 2), 0.4, np.float32)
        with pytest.raises(
            WorldError, match="world 1 raised in step: RuntimeError: motor driver fault"
        ) as e:
            vec.step(act)
        assert e.value.worlds == [1]
        for k in (0, 2):
            o, *_ = envs[k].step(act[k])
            _same(vec.unwrapped._obs[k], o, f"world {k}")
        inner.step = real_step
        obs, rew, _, _, infos = vec.step(act)
        assert rew[1] == 0.0 and infos["time"][1] == 0.0  # world 1 was reset
        for k in (0, 2):
            o, r, *_ = envs[k].step(act[k])
            _same(_world(obs, k), o, f"world {k} after")
            assert rew[k] == r
    finally:
        vec.close()
        for env in envs:
            env.close()


def test_reset_mask_and_disabled_autoreset():
    vec = _native(max_episode_steps=1, autoreset_mode="Disabled")
    try:
        vec.reset(seed=0)
        act = np.zeros((K, N, 2), np.float32)
        _, _, _, trunc, _ = vec.step(act)
        assert trunc.all()
        with pytest.raises(
            WorldError, match="world 0 raised in step: RuntimeError: its episode ended"
        ):
            vec.step(act)
        mask = np.array([True, False, True])
        _, infos = vec.reset(seed=[3, None, 4], options={"reset_mask": mask})
        assert list(infos["_time"]) == [True, False, True]
        with pytest.raises(ValueError, match="reset_mask"):
            vec.reset(options={"reset_mask": [True] * K})
    finally:
        vec.close()
