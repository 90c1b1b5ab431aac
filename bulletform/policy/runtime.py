"""The runtime policy: :class:`Policy` acts on observations (batched, decentralised, with held
messages under impaired links, ensembles, the fused fast path, a forward dead band).

Policy files are read and written by :mod:`bulletform.policy.checkpoint`; ``load_policy`` there
returns a :class:`Policy`.
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

import numpy as np
import torch

from bulletform.kinematics import forward_deadband
from bulletform.policy.model import FormationPolicy

if TYPE_CHECKING:
    from bulletform.policy.messages import Mailboxes


def check_deadband(value) -> float:
    """A forward dead band: a number in [0, 1) (fraction of full wheel speed)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < 1:
        raise ValueError(f"forward_deadband must be a number in [0, 1), got {value!r}")
    return float(value)


def check_smoothing(value) -> float:
    """A command filter's weight on the previous command: a number in [0, 1)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < 1:
        raise ValueError(f"action_smoothing must be a number in [0, 1), got {value!r}")
    return float(value)


KEPT_STEPS = 200  # steps of team features a policy keeps for old messages (10 s)


class Policy:
    """A loaded policy: ``act(obs, decentralized=False) -> float32 (N, 2)``.

    ``model`` is one :class:`FormationPolicy` or a list of them (an ensemble): each robot then runs
    every member (each with its own feature exchange) and applies the mean of their actions.
    ``forward_deadband`` (default 0 = off): each robot zeroes the forward part of its own action
    when it is below this fraction of full speed (:func:`~bulletform.kinematics.forward_deadband`),
    a local output stage after the network (docs/experiments.md, "A forward dead band": it did not
    help).
    ``action_smoothing`` a (default 0 = off): each robot low-passes its own commands,
    ``u_t = a u_(t-1) + (1 - a) pi_t`` (the network's output ``pi_t``; the first step of an
    episode, after :meth:`reset`, takes ``pi_t`` as it is), before the dead band
    (docs/experiments.md, "Lever: a command filter": it did not help either).
    """

    def __init__(
        self,
        model: FormationPolicy | list[FormationPolicy],
        metadata: dict | None = None,
        fast: bool = False,
        forward_deadband: float = 0.0,
        action_smoothing: float = 0.0,
    ):
        self.models = [m.eval() for m in (model if isinstance(model, list) else [model])]
        if not self.models:
            raise ValueError("a policy needs at least one network")
        self.model = self.models[0]  # the network (the first member of an ensemble)
        self.metadata = metadata or {}
        self.forward_deadband = check_deadband(forward_deadband)
        self.action_smoothing = check_smoothing(action_smoothing)
        self._last_command: np.ndarray | None = None  # the last command (action_smoothing)
        self.task = self.metadata.get("task")
        # environment keywords the policy was trained with (e.g. landmark_body); evaluation uses them
        self.env_kwargs = dict(self.metadata.get("env_kwargs") or {})
        self.reset()
        self._fast = None
        if fast:
            from bulletform.policy.fast import FastPolicy

            self._fast = [FastPolicy(m) for m in self.models]

    @property
    def is_ensemble(self) -> bool:
        return len(self.models) > 1

    def expected_maps(self) -> dict:
        """The map settings this policy was trained on (``OccupancyMaps.settings``)."""
        return {
            "task": self.task,
            "map_frame": self.env_kwargs.get("map_frame", "body"),
            "landmark_body": self.env_kwargs.get("landmark_body", "robot"),
        }

    def check_maps(self, occupancy) -> None:
        """``ValueError`` if ``occupancy`` carries env settings (an env's ``OccupancyMaps``)
        other than those this policy was trained with; maps that carry none are not checked."""
        settings = getattr(occupancy, "settings", None)
        if not settings or self.task is None:
            return
        want = self.expected_maps()
        bad = sorted(k for k, v in want.items() if settings.get(k) != v)
        if bad:
            got = ", ".join(f"{k}={settings.get(k)!r}" for k in bad)
            need = ", ".join(f"{k}={want[k]!r}" for k in bad)
            raise ValueError(
                f"this {self.task} policy was trained on maps with {need}, but these come from an "
                f"env with {got}: make its env with policy.make_env() (or pass "
                f"**policy.env_kwargs to gymnasium.make)"
            )

    def make_env(self, **overrides):
        """``gymnasium.make`` of this policy's task with the env keywords it was trained with
        (``env_kwargs``), updated by ``overrides`` (e.g. ``num_robots=9``)."""
        import gymnasium as gym

        from bulletform import ENV_IDS

        if self.task not in ENV_IDS:
            raise ValueError(f"policy has no known task ({self.task!r}); tasks: {list(ENV_IDS)}")
        return gym.make(ENV_IDS[self.task], **{**self.env_kwargs, **overrides})

    def act(
        self, obs: dict, decentralized: bool = False, message_age: np.ndarray | None = None
    ) -> np.ndarray:
        """Actions ``(N, 2)``. With ``obs["message_age"]`` (an env with impaired communication;
        ``message_age`` overrides it) each robot aggregates the latest message it holds from
        each neighbour (:mod:`bulletform.policy.messages`); the policy then keeps the team's
        recent features, so call :meth:`reset` at the start of every episode."""
        occ, gso = obs["occupancy"], obs["gso"]
        self.check_maps(occ)
        if message_age is None:
            message_age = obs.get("message_age")
        if message_age is not None:
            if np.max(message_age) > self._max_age:
                raise ValueError(
                    f"a message {int(np.max(message_age))} steps old, but this policy keeps "
                    f"features for {self._max_age}: call reset(max_age=...) with the env's "
                    "impairments.message_max_age_steps"
                )
            acts = [
                self._act_held(k, occ, gso, message_age, decentralized)
                for k in range(len(self.models))
            ]
            self._step += 1
        elif decentralized:
            acts = [m.act_decentralized(occ, gso) for m in self.models]
        elif self._fast is not None:
            acts = [f.act(occ, gso) for f in self._fast]
        else:
            acts = [m.act_batched(occ, gso) for m in self.models]
        out = acts[0] if len(acts) == 1 else np.mean(acts, axis=0).astype(np.float32)
        if self.action_smoothing:
            a, last = self.action_smoothing, self._last_command
            if last is not None and last.shape == out.shape:  # else a new team: start afresh
                out = (a * last + (1 - a) * out).astype(np.float32)
            self._last_command = out
        return forward_deadband(out, self.forward_deadband)

    def reset(self, max_age: int = KEPT_STEPS) -> None:
        """Forget the features kept for stale messages (a new episode); ``max_age``: the oldest
        message, in steps, that it can act on (at least the env's
        ``Impairments.message_max_age_steps``, 20 by default)."""
        self._step = 0
        self._last_command = None  # the filter's state (action_smoothing)
        self._max_age = int(max_age)
        self._history: list[deque[torch.Tensor]] = [
            deque(maxlen=self._max_age + 1) for _ in self.models
        ]
        self._mail: list[Mailboxes | None] = [None for _ in self.models]

    @torch.no_grad()
    def _act_held(self, k, occ, gso, message_age, decentralized) -> np.ndarray:
        from bulletform.policy.messages import Mailboxes, aggregate_held

        model = self.models[k]
        if model.gnn.k != 1:
            raise ValueError(
                f"impaired communication needs a one-hop network; this one has k = {model.gnn.k}"
            )
        aggr, gnn, head = model.config.aggregation, model.gnn, model.head
        age = np.asarray(message_age)
        if decentralized:  # each robot: its own map, its own mailbox (the eager network)
            n = len(occ)
            if self._mail[k] is None:
                self._mail[k] = Mailboxes(n, self._max_age)
            mail = self._mail[k]
            xs = [model.encoder(model.maps_tensor(occ[i : i + 1]))[0] for i in range(n)]
            mail.send(self._step, xs)
            mail.receive(self._step, age)
            out = []
            for i in range(n):
                held = mail.aggregate(i, np.flatnonzero(np.asarray(gso[i]) > 0.5), age, aggr)
                out.append(
                    head(gnn.combine([xs[i], torch.zeros_like(xs[i]) if held is None else held]))
                )
            return torch.stack(out).numpy().astype(np.float32)
        if self._fast is not None:
            fast = self._fast[k].model
            maps = model.maps_tensor(occ).contiguous(memory_format=torch.channels_last)
            x = fast.encoder(maps)
            gnn, head = fast.gnn, fast.head
        else:
            x = model.encoder(model.maps_tensor(occ))
        self._history[k].appendleft(x)
        held = aggregate_held(list(self._history[k]), age, gso, aggr)
        return head(gnn.combine([x, held])).numpy().astype(np.float32)

    __call__ = act
