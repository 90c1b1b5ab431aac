"""The formation envs as TorchRL environments. :class:`FormationTorchRLEnv` is written against
:class:`~bulletform.envs.pettingzoo_env.FormationParallelEnv` directly and gives the specs, keys
and values of TorchRL's own ``PettingZooWrapper`` around that view (``wrapper=True``), tested
step for step, at a fraction of its cost per step.

The mobile robots form one group, ``robots`` (batch ``[N]``); each robot observes
``("robots", "observation", "occupancy")`` (uint8 100 × 100, its own map) and
``("robots", "observation", "gso_row")`` (float32 (N_all,), its Gabriel neighbours over all robots,
landmarks included: the neighbour indices are its nonzero entries), and acts with
``("robots", "action")`` (float32 (2,), wheel speeds in [-1, 1]). ``num_envs = K > 1`` stacks K
worlds in one process (TorchRL's ``SerialEnv``, batch ``[K]``).
"""

from __future__ import annotations

import numpy as np
import torch

try:
    from tensordict import TensorDict, TensorDictBase
    from torchrl.data import Bounded, Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase
except ImportError as exc:  # pragma: no cover - depends on the install
    raise ImportError(
        "the TorchRL env needs the marl extra: pip install 'bulletform[marl]'"
    ) from exc

GROUP = "robots"
_TORCH_DTYPES = {
    np.dtype(np.uint8): torch.uint8,
    np.dtype(np.float32): torch.float32,
    np.dtype(np.int64): torch.int64,
}


def make_torchrl_env(
    task: str = "triangulation",
    num_robots: int | None = None,
    num_envs: int = 1,
    max_steps: int = 1200,
    wrapper: bool = False,
    **env_kwargs,
):
    """A TorchRL env of ``task`` (``num_envs`` worlds; keywords as for
    :class:`~bulletform.envs.pettingzoo_env.FormationParallelEnv`, e.g. ``reward="robot"`` for
    each robot its own reward): :class:`FormationTorchRLEnv`, or with ``wrapper=True`` TorchRL's
    ``PettingZooWrapper`` around the PettingZoo view (the same data, slower)."""
    if isinstance(num_envs, bool) or not (isinstance(num_envs, int) and num_envs >= 1):
        raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    from torchrl.envs import PettingZooWrapper, SerialEnv

    from bulletform.envs.pettingzoo_env import FormationParallelEnv

    def one():
        if not wrapper:
            return FormationTorchRLEnv(task, num_robots, max_steps=max_steps, **env_kwargs)
        pz = FormationParallelEnv(task, num_robots, max_steps=max_steps, **env_kwargs)
        return PettingZooWrapper(
            env=pz,
            group_map={GROUP: list(pz.possible_agents)},
            use_mask=False,
            categorical_actions=False,
        )

    return one() if num_envs == 1 else SerialEnv(num_envs, one)


class FormationTorchRLEnv(EnvBase):
    """One world of ``task`` as a TorchRL env written against the PettingZoo view directly:
    the same specs, keys and values as TorchRL's ``PettingZooWrapper`` around that view (tested
    step for step), without the wrapper's per-robot spec indexing (at N = 5 with the LIDAR on,
    6.7 against 57.7 ms a step; docs/experiments.md). Batch ``[]``; the group ``robots`` has batch ``[M]``, the mobile robots.

    Like the wrapper, it resets once when built (to read the info keys) and ``set_seed(s)``
    resets with seed ``s``; ``reset(seed=...)`` passes the seed on. The episode ends, for every
    robot, after ``max_steps`` steps (truncation); no robot terminates.
    """

    def __init__(
        self,
        task: str = "triangulation",
        num_robots: int | None = None,
        max_steps: int = 1200,
        **env_kwargs,
    ):
        from bulletform.envs.pettingzoo_env import FormationParallelEnv

        super().__init__(batch_size=torch.Size([]), allow_done_after_reset=True)
        self.pz = FormationParallelEnv(task, num_robots, max_steps=max_steps, **env_kwargs)
        self.agents = list(self.pz.possible_agents)
        self.seed: int | None = None
        m = len(self.agents)
        space = self.pz.observation_space(self.agents[0])
        observation = Composite(
            {
                key: Bounded(
                    low=torch.as_tensor(box.low).expand(m, *box.shape).clone(),
                    high=torch.as_tensor(box.high).expand(m, *box.shape).clone(),
                    shape=(m, *box.shape),
                    dtype=_TORCH_DTYPES[np.dtype(box.dtype)],
                )
                for key, box in space.spaces.items()
            },
            shape=(m,),
        )
        _, infos = self.pz.reset(seed=self.seed)  # as the wrapper does, to read the info keys
        self._info_keys = list(infos[self.agents[0]])
        info = Composite(
            {
                key: Unbounded(shape=(m, *torch.as_tensor(value).shape))
                for key, value in infos[self.agents[0]].items()
            },
            shape=(m,),
        )
        self.observation_spec = Composite(
            {GROUP: Composite({"observation": observation, "info": info}, shape=(m,))}
        )
        self.action_spec = Composite(
            {GROUP: Composite({"action": Bounded(-1.0, 1.0, (m, 2))}, shape=(m,))}
        )
        self.reward_spec = Composite({GROUP: Composite({"reward": Unbounded((m, 1))}, shape=(m,))})
        flags = ("done", "terminated", "truncated")
        self.done_spec = Composite(
            {
                **{f: Categorical(2, (1,), dtype=torch.bool) for f in flags},
                GROUP: Composite(
                    {f: Categorical(2, (m, 1), dtype=torch.bool) for f in flags}, shape=(m,)
                ),
            }
        )

    def _group(self, obs: dict, infos: dict) -> dict:
        """The group's observation and info entries, robots stacked in agent order."""
        a = self.agents
        observation = {k: torch.as_tensor(np.stack([obs[x][k] for x in a])) for k in obs[a[0]]}
        info = {
            k: torch.as_tensor(np.stack([infos[x][k] for x in a]), dtype=torch.float32)
            for k in self._info_keys
        }
        m = len(a)
        return {
            "observation": TensorDict(observation, batch_size=[m]),
            "info": TensorDict(info, batch_size=[m]),
        }

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        obs, infos = self.pz.reset(**kwargs)
        m = len(self.agents)
        no = torch.zeros((m, 1), dtype=torch.bool)
        group = {**self._group(obs, infos), "done": no, "terminated": no, "truncated": no.clone()}
        one = torch.zeros(1, dtype=torch.bool)
        return TensorDict(
            {GROUP: TensorDict(group, batch_size=[m]), "done": one, "terminated": one.clone(),
             "truncated": one.clone()},
            batch_size=[],
        )  # fmt: skip

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((GROUP, "action")).detach().cpu().numpy()
        obs, rewards, terms, truncs, infos = self.pz.step(
            {x: action[k] for k, x in enumerate(self.agents)}
        )
        a, m = self.agents, len(self.agents)
        col = lambda d: torch.tensor([[bool(d[x])] for x in a])  # noqa: E731
        term, trunc = col(terms), col(truncs)
        group = {
            **self._group(obs, infos),
            "reward": torch.tensor([[rewards[x]] for x in a], dtype=torch.float32),
            "done": term | trunc,
            "terminated": term,
            "truncated": trunc,
        }
        return TensorDict(
            {
                GROUP: TensorDict(group, batch_size=[m]),
                "done": (term | trunc).any().reshape(1),
                "terminated": term.any().reshape(1),
                "truncated": trunc.any().reshape(1),
            },
            batch_size=[],
        )

    def _set_seed(self, seed: int | None) -> None:
        self.seed = seed
        self.reset(seed=seed)

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.pz.close()
        super().close(raise_if_closed=raise_if_closed)
