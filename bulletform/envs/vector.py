"""A native vector env: K worlds of one task in this process, for
``gymnasium.make_vec(id, num_envs=K, vectorization_mode="vector_entry_point", ...)``.

Each world is a task env with its own pybullet client, so a world's observations, rewards and
infos are those of a separate env with the same seed, bit for bit; the batch layout, seeding
(``seed + k``) and autoreset ("next step") are those of Gymnasium's ``SyncVectorEnv``. The ray casts
are not batched across worlds (``docs/deviations.md``).
"""

from __future__ import annotations

import inspect
import numbers
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array

from bulletform.envs.base import FormationEnvBase
from bulletform.envs.circle import CircleFormationEnv
from bulletform.envs.formation import FormationEnv
from bulletform.envs.line import LineFormationEnv

AUTORESET_MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED)


class WorldError(RuntimeError):
    """One or more worlds raised inside ``step``/``reset``; ``worlds`` lists their indices. The
    other worlds finished the call; the failed ones are reset by the next ``step`` (autoreset
    "next step") or must be reset with ``options={"reset_mask": ...}`` (autoreset disabled)."""

    def __init__(self, errors: Mapping[int, BaseException], call: str):
        self.worlds = sorted(errors)
        self.errors = dict(errors)
        first = self.worlds[0]
        super().__init__(
            f"world {first} raised in {call}: {type(errors[first]).__name__}: {errors[first]}"
            + (f" (also worlds {self.worlds[1:]})" if len(self.worlds) > 1 else "")
        )


def _keywords(env_class) -> set[str]:
    """The keywords ``env_class(...)`` takes: its own and those of the base env."""
    names = set()
    for cls in (env_class, FormationEnvBase):
        for name, prm in inspect.signature(cls.__init__).parameters.items():
            if prm.kind in (prm.POSITIONAL_OR_KEYWORD, prm.KEYWORD_ONLY) and name != "self":
                names.add(name)
    return names - {"task"}


class FormationVectorEnv(VectorEnv):
    """``num_envs`` worlds of ``env_class`` (a task env), stepped in turn in this process.

    ``max_episode_steps``: truncation after that many steps (``make_vec`` passes the spec's
    1200); ``autoreset_mode``: ``AutoresetMode.NEXT_STEP`` (default, as ``SyncVectorEnv``) or
    ``DISABLED``; every other keyword goes to each world's env. A world that raises surfaces as a
    :class:`WorldError` naming it, after the other worlds have finished the same call.
    """

    def __init__(
        self,
        env_class,
        num_envs: int,
        *,
        max_episode_steps: int | None = 1200,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **kwargs,
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, numbers.Integral) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool)
            or not isinstance(max_episode_steps, numbers.Integral)
            or max_episode_steps < 1
        ):
            raise ValueError(
                f"max_episode_steps must be None or an integer >= 1, got {max_episode_steps!r}"
            )
        mode = AutoresetMode(autoreset_mode)
        if mode not in AUTORESET_MODES:
            raise ValueError(
                f"autoreset_mode must be one of {[m.value for m in AUTORESET_MODES]}, got {mode.value!r}"
            )
        unknown = set(kwargs) - _keywords(env_class)
        if unknown:
            raise TypeError(
                f"{env_class.__name__} vector env: unknown keyword(s) {sorted(unknown)}; "
                f"it takes {sorted(_keywords(env_class) | {'max_episode_steps', 'autoreset_mode'})}"
            )
        self.num_envs = int(num_envs)
        self.max_episode_steps = max_episode_steps
        self.autoreset_mode = mode
        self.metadata = {**env_class.metadata, "autoreset_mode": mode}
        self.render_mode = kwargs.get("render_mode")
        self.envs: list[FormationEnvBase] = []
        try:
            for _ in range(self.num_envs):
                self.envs.append(env_class(**kwargs))
        except BaseException:
            self.close_extras()
            raise
        first = self.envs[0]
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._obs: list[Any] = [None] * self.num_envs  # each world's latest observation
        # the worlds whose episode ended at the last step (the next step resets them)
        self._autoreset: np.ndarray = np.zeros(self.num_envs, dtype=np.bool_)
        self._reset_done: bool = False

    # ---- Gymnasium's vector API ------------------------------------------------------------
    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        """Reset every world (or those of ``options["reset_mask"]``); ``seed``: None, an int
        (world k gets ``seed + k``) or one seed per world."""
        seeds: list[int | None]
        if seed is None or isinstance(seed, (int, np.integer)):
            seeds = [None if seed is None else int(seed) + k for k in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed: {len(seeds)} seeds for {self.num_envs} worlds")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=np.bool_)
        elif not (
            isinstance(mask, np.ndarray)
            and mask.dtype == np.bool_
            and mask.shape == (self.num_envs,)
        ):
            raise ValueError(
                f"options['reset_mask'] must be a bool ndarray of shape ({self.num_envs},)"
            )
        elif not self._reset_done and not mask.all():
            raise ValueError("the first reset() must reset every world (no reset_mask)")
        infos: dict[str, Any] = {}
        errors: dict[int, Exception] = {}
        for k in np.flatnonzero(mask):
            try:
                self._obs[k], info = self.envs[k].reset(seed=seeds[k], options=options)
            except Exception as e:  # noqa: BLE001 - surfaced with the world's index below
                errors[int(k)] = e
                continue
            self._autoreset[k] = False
            infos = self._add_info(infos, info, int(k))
        self._reset_done = True
        if errors:
            self._autoreset[list(errors)] = True
            raise WorldError(errors, "reset") from next(iter(errors.values()))
        return self._batch(), infos

    def step(self, actions):
        """Step every world with ``actions (K, N, 2)``; a world whose episode ended at the last
        step is reset instead (reward 0, autoreset "next step")."""
        if not self._reset_done:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions, dtype=np.float32)
        if a.shape != self.action_space.shape:
            raise ValueError(f"actions must have shape {self.action_space.shape}, got {a.shape}")
        checked = []
        for k, env in enumerate(self.envs):  # every world's action is checked before any steps
            try:
                checked.append(env._check_action(a[k]))
            except ValueError as e:
                raise ValueError(f"actions[{k}]: {e}") from None
        rewards = np.zeros(self.num_envs, dtype=np.float64)
        terminations = np.zeros(self.num_envs, dtype=np.bool_)
        truncations = np.zeros(self.num_envs, dtype=np.bool_)
        infos: dict[str, Any] = {}
        errors: dict[int, Exception] = {}
        for k, env in enumerate(self.envs):
            try:
                if self._autoreset[k]:  # reward 0, not ended
                    if self.autoreset_mode is AutoresetMode.DISABLED:
                        raise RuntimeError(
                            "its episode ended: reset it (options={'reset_mask': ...})"
                        )
                    self._obs[k], info = env.reset()
                else:
                    self._obs[k], rewards[k], terminations[k], trunc, info = env.step(checked[k])
                    # the env counts its steps since reset (FormationEnvBase._steps)
                    limit = (
                        self.max_episode_steps is not None and env._steps >= self.max_episode_steps
                    )
                    truncations[k] = trunc or limit
            except Exception as e:  # noqa: BLE001 - surfaced with the world's index below
                errors[k] = e
                continue
            infos = self._add_info(infos, info, k)
        self._autoreset = terminations | truncations
        if errors:
            self._autoreset[list(errors)] = True
            raise WorldError(errors, "step") from next(iter(errors.values()))
        return self._batch(), rewards, terminations, truncations, infos

    def render(self):
        """Each world's ``render()`` (a tuple of RGB images with ``render_mode="rgb_array"``)."""
        return tuple(env.render() for env in self.envs)

    def close_extras(self, **kwargs):
        for env in self.envs:
            env.close()

    def _batch(self):
        """The worlds' latest observations stacked into a fresh batch (K first)."""
        return concatenate(
            self.single_observation_space,
            self._obs,
            create_empty_array(self.single_observation_space, self.num_envs),
        )


def formation_vector(num_envs: int, **kwargs) -> FormationVectorEnv:
    """``vector_entry_point`` of ``bulletform/Formation-v0``."""
    return FormationVectorEnv(FormationEnv, num_envs, **kwargs)


def line_vector(num_envs: int, **kwargs) -> FormationVectorEnv:
    """``vector_entry_point`` of ``bulletform/LineFormation-v0``."""
    return FormationVectorEnv(LineFormationEnv, num_envs, **kwargs)


def circle_vector(num_envs: int, **kwargs) -> FormationVectorEnv:
    """``vector_entry_point`` of ``bulletform/CircleFormation-v0``."""
    return FormationVectorEnv(CircleFormationEnv, num_envs, **kwargs)
