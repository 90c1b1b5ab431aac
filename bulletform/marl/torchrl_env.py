"""The formation envs as TorchRL environments: TorchRL's own PettingZoo wrapper around
:class:`~bulletform.envs.pettingzoo_env.FormationParallelEnv`, so every observation, reward and
info is the PettingZoo view's, unchanged (tested).

The mobile robots form one group, ``robots`` (batch ``[N]``); each robot observes
``("robots", "observation", "occupancy")`` (uint8 100 × 100, its own map) and
``("robots", "observation", "gso_row")`` (float32 (N_all,), its Gabriel neighbours over all robots,
landmarks included: the neighbour indices are its nonzero entries), and acts with
``("robots", "action")`` (float32 (2,), wheel speeds in [-1, 1]). ``num_envs = K > 1`` stacks K
worlds in one process (TorchRL's ``SerialEnv``, batch ``[K]``).
"""

from __future__ import annotations

GROUP = "robots"


def make_torchrl_env(
    task: str = "triangulation",
    num_robots: int | None = None,
    num_envs: int = 1,
    max_steps: int = 1200,
    **env_kwargs,
):
    """A TorchRL env of ``task`` (``num_envs`` worlds; keywords as for
    :class:`~bulletform.envs.pettingzoo_env.FormationParallelEnv`, e.g. ``reward="robot"`` for
    each robot its own reward)."""
    if not (isinstance(num_envs, int) and num_envs >= 1):
        raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    try:
        from torchrl.envs import PettingZooWrapper, SerialEnv
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError(
            "the TorchRL env needs the marl extra: pip install 'bulletform[marl]'"
        ) from exc
    from bulletform.envs.pettingzoo_env import FormationParallelEnv

    def one():
        pz = FormationParallelEnv(task, num_robots, max_steps=max_steps, **env_kwargs)
        return PettingZooWrapper(
            env=pz,
            group_map={GROUP: list(pz.possible_agents)},
            use_mask=False,
            categorical_actions=False,
        )

    return one() if num_envs == 1 else SerialEnv(num_envs, one)
