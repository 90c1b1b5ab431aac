"""PettingZoo ``ParallelEnv`` view of the formation envs (optional dependency ``pettingzoo``).

Agents ``robot_0 … robot_{M-1}`` are the mobile robots. Each agent observes its own occupancy map
and its row of the GSO (over all N robots, landmarks included); it acts with its own ``[u_L, u_R]``.
Every agent gets the team reward ``-formation_error``; with ``reward="robot"`` (an env keyword)
each gets its own, ``info["robot_reward"][i]`` (:func:`bulletform.rewards.robot_rewards`). With impaired communication its
observation also holds ``message_age_row`` (how old the newest message it holds from each robot
is, -1 = none). Its info holds its ``expert_action``, the team's ``formation_error`` (E_g/d*), its
true ``position`` (m) and ``heading`` (rad) and, when the env reports them (impairments), whether
it is ``stopped`` or ``present``. The Gymnasium env underneath is ``.env``.
"""

from __future__ import annotations

import functools

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from bulletform.envs.factory import make_env
from bulletform.occupancy import MAP_SIZE


class FormationParallelEnv(ParallelEnv):
    """The mobile robots of one formation env as PettingZoo agents (see the module docstring).

    ``task``, ``num_robots`` and ``**kwargs`` go to :func:`~bulletform.envs.factory.make_env`;
    an episode is truncated after ``max_steps`` steps (1200 = 60 s).
    """

    metadata = {"name": "bulletform_formation_v0", "render_modes": ["rgb_array"]}

    def __init__(
        self,
        task: str = "triangulation",
        num_robots: int | None = None,
        max_steps: int = 1200,
        **kwargs,
    ):
        self.env = make_env(task, num_robots, **kwargs)
        self.n = self.env.num_robots
        self.mobile = np.flatnonzero(~self.env.landmark_mask)
        self.possible_agents = [f"robot_{i}" for i in self.mobile]
        self.agents: list[str] = []
        self.max_steps = max_steps
        self.render_mode = self.env.render_mode
        self._steps = 0

    @functools.cache  # noqa: B019 - spaces are fixed per agent
    def observation_space(self, agent):
        entries = {
            "occupancy": spaces.Box(0, 1, (MAP_SIZE, MAP_SIZE), np.uint8),
            "gso_row": spaces.Box(0.0, 1.0, (self.n,), np.float32),
        }
        team = self.env.observation_space
        if "message_age" in team.spaces:  # impaired communication
            age = team["message_age"]
            entries["message_age_row"] = spaces.Box(-1, int(age.high.max()), (self.n,), np.int64)
        return spaces.Dict(entries)

    @functools.cache  # noqa: B019
    def action_space(self, agent):
        return spaces.Box(-1.0, 1.0, (2,), np.float32)

    def _split(self, obs):
        out = {}
        for a, i in zip(self.agents, self.mobile, strict=True):
            out[a] = {"occupancy": obs["occupancy"][i], "gso_row": obs["gso"][i]}
            if "message_age" in obs:
                out[a]["message_age_row"] = obs["message_age"][i]
        return out

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        self._steps = 0
        # PettingZoo passes arbitrary options; the env itself rejects keys it does not know
        keys = ("positions", "headings", "impairments")
        known = {k: v for k, v in (options or {}).items() if k in keys}
        obs, info = self.env.reset(seed=seed, options=known)
        return self._split(obs), self._infos(info)

    def _infos(self, info: dict) -> dict:
        """Each agent's share of the env's info: its expert action and, when the env reports
        them (impairments), its ``stopped`` / ``present`` flag."""
        out = {}
        for a, i in zip(self.agents, self.mobile, strict=True):
            out[a] = {
                "expert_action": info["expert_action"][i],
                "formation_error": info["formation_error"],
                "position": info["positions"][i],
                "heading": float(info["headings"][i]),
            }
            for key in ("stopped", "present"):
                if key in info:
                    out[a][key] = bool(info[key][i])
        return out

    def step(self, actions):
        act = np.zeros((self.n, 2), np.float32)
        for a, i in zip(self.agents, self.mobile, strict=True):
            act[i] = actions[a]
        obs, reward, _, _, info = self.env.step(act)
        self._steps += 1
        trunc = self._steps >= self.max_steps
        out = self._split(obs)
        own = info.get("robot_reward")  # reward="robot": each agent its own
        rewards = {
            a: float(reward if own is None else own[i])
            for a, i in zip(self.agents, self.mobile, strict=True)
        }
        infos = self._infos(info)
        terms = {a: False for a in self.agents}
        truncs = {a: trunc for a in self.agents}
        if trunc:
            self.agents = []
        return out, rewards, terms, truncs, infos

    def render(self):
        return self.env.render()

    def close(self):
        self.env.close()
