"""Checkpoint format and ``load_policy``. Files are read with ``torch.load(weights_only=True)``: no code runs.

A policy file is a dict ``{"format": "bulletform-policy", "version": 1, "config": {...},
"state_dict": {...}, "metadata": {...}}`` with only tensors, numbers, strings, lists and dicts.
An *ensemble* file holds ``"members": [{"config", "state_dict", "metadata"}, ...]`` instead of
``config`` and ``state_dict``: networks trained for the same task, whose actions are averaged.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import tempfile
from collections import deque
from pathlib import Path

import numpy as np
import torch

from bulletform.kinematics import forward_deadband
from bulletform.policy.model import FormationPolicy, PolicyConfig

FORMAT = "bulletform-policy"
VERSION = 1
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
SHIPPED = {  # shipped name -> its task
    "triangulation": "triangulation",
    "line": "line",
    "circle": "circle",
    "triangulation-robust": "triangulation",  # trained under impairments, issue 39
    "triangulation-scale": "triangulation",  # trained on team sizes 4-20, issue 38
}  # a second network of a task ships under another name with the same task


def atomic_torch_save(obj, path: str | Path) -> None:
    """Write ``obj`` to a temporary file beside ``path`` and rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    os.close(fd)
    os.chmod(tmp, 0o644)  # an ordinary file once renamed, not mkstemp's owner-only 0600
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def save_policy(path: str | Path, model: FormationPolicy, metadata: dict | None = None) -> None:
    meta = json.loads(json.dumps(metadata or {}))  # plain JSON types only
    atomic_torch_save(
        {
            "format": FORMAT,
            "version": VERSION,
            "config": model.config.to_dict(),
            "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
            "metadata": meta,
        },
        path,
    )


def save_ensemble(path: str | Path, members: list[dict], metadata: dict | None = None) -> None:
    """Write an ensemble file from policy dicts (as :func:`read_checkpoint` returns them)."""
    if len(members) < 2:
        raise ValueError(f"an ensemble needs at least 2 members, got {len(members)}")
    atomic_torch_save(
        {
            "format": FORMAT,
            "version": VERSION,
            "members": [
                {
                    "config": m["config"],
                    "state_dict": m["state_dict"],
                    "metadata": json.loads(json.dumps(m.get("metadata", {}))),
                }
                for m in members
            ],
            "metadata": json.loads(json.dumps(metadata or {})),
        },
        path,
    )


def read_checkpoint(path: str | Path) -> dict:
    """Load a checkpoint dict safely; ``ValueError`` for pickled code, garbage or a wrong format."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise ValueError(
            f"{path}: refused: it holds pickled objects other than tensors ({exc})"
        ) from exc
    except Exception as exc:  # noqa: BLE001 - any other failure means "not a checkpoint"
        raise ValueError(
            f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc})"
        ) from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{path}: not a bulletform policy checkpoint")
    if data.get("version") != VERSION:
        raise ValueError(f"{path}: checkpoint version {data.get('version')}, expected {VERSION}")
    return data


def model_from_checkpoint(data: dict, source: str = "checkpoint") -> FormationPolicy:
    try:
        config = PolicyConfig(**data["config"])
    except TypeError as exc:
        raise ValueError(f"{source}: unknown architecture config {data['config']} ({exc})") from exc
    model = FormationPolicy(config)
    expected = model.state_dict()
    got = data["state_dict"]
    missing = sorted(set(expected) - set(got))
    unexpected = sorted(set(got) - set(expected))
    shapes = [
        f"{k}: {tuple(got[k].shape)} vs {tuple(v.shape)}"
        for k, v in expected.items()
        if k in got and tuple(got[k].shape) != tuple(v.shape)
    ]
    if missing or unexpected or shapes:
        raise ValueError(
            f"{source}: architecture mismatch: missing {missing[:5]}, unexpected {unexpected[:5]}, "
            f"shape mismatch {shapes[:5]}"
        )
    model.load_state_dict(got)
    return model.eval()


def models_from_checkpoint(data: dict, source: str = "checkpoint") -> list[FormationPolicy]:
    """The network of a policy file, or every member of an ensemble file, in file order."""
    if "members" not in data:
        return [model_from_checkpoint(data, source)]
    members = data["members"]
    if not isinstance(members, list) or not members:
        raise ValueError(f"{source}: an ensemble file needs a non-empty list of members")
    return [model_from_checkpoint(m, f"{source} member {k}") for k, m in enumerate(members)]


def check_deadband(value) -> float:
    """A forward dead band: a number in [0, 1) (fraction of full wheel speed)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < 1:
        raise ValueError(f"forward_deadband must be a number in [0, 1), got {value!r}")
    return float(value)


class Policy:
    """A loaded policy: ``act(obs, decentralized=False) -> float32 (N, 2)``.

    ``model`` is one :class:`FormationPolicy` or a list of them (an ensemble): each robot then runs
    every member (each with its own feature exchange) and applies the mean of their actions.
    ``forward_deadband`` (default 0 = off): each robot zeroes the forward part of its own action
    when it is below this fraction of full speed (:func:`~bulletform.kinematics.forward_deadband`),
    a local output stage after the network (README "Holding versus reaching": it did not help).
    """

    def __init__(
        self,
        model: FormationPolicy | list[FormationPolicy],
        metadata: dict | None = None,
        fast: bool = False,
        forward_deadband: float = 0.0,
    ):
        self.models = [m.eval() for m in (model if isinstance(model, list) else [model])]
        if not self.models:
            raise ValueError("a policy needs at least one network")
        self.model = self.models[0]  # the network (the first member of an ensemble)
        self.metadata = metadata or {}
        self.forward_deadband = check_deadband(forward_deadband)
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
        """Actions ``(N, 2)``. ``message_age`` (``info["message_age"]`` of an env with impaired
        communication): each robot aggregates the latest message it holds from each neighbour
        (:mod:`bulletform.policy.messages`); the policy then keeps the team's recent features,
        so call :meth:`reset` at the start of every episode."""
        occ, gso = obs["occupancy"], obs["gso"]
        self.check_maps(occ)
        if message_age is not None:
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
        return forward_deadband(out, self.forward_deadband)

    def reset(self, max_age: int = 20) -> None:
        """Forget the features kept for stale messages (a new episode); ``max_age``: the oldest
        message, in steps, the env hands out (``Impairments.message_max_age_steps``)."""
        self._step = 0
        self._max_age = int(max_age)
        self._history = [deque(maxlen=self._max_age + 1) for _ in self.models]
        self._mail = [None for _ in self.models]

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
                z = torch.cat([xs[i], torch.zeros_like(xs[i]) if held is None else held])
                out.append(head(gnn.activation(gnn.lin(z))))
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
        return (
            head(gnn.activation(gnn.lin(torch.cat([x, held], dim=-1)))).numpy().astype(np.float32)
        )

    __call__ = act


def resolve(name_or_path: str | Path) -> Path:
    if str(name_or_path) in SHIPPED:
        path = WEIGHTS_DIR / f"{name_or_path}.pt"
        if not path.is_file():
            raise FileNotFoundError(
                f"shipped policy {name_or_path!r} is not trained yet (no {path})"
            )
        return path
    path = Path(name_or_path)
    if not path.is_file():
        raise FileNotFoundError(
            f"unknown policy {str(name_or_path)!r}: not a file, and the shipped names are "
            f"{', '.join(SHIPPED)}"
        )
    return path


def policy_fingerprint(name_or_path: str | Path) -> str:
    """SHA-256 (hex) of a policy's weights file: what a learned trial's row is tied to."""
    return hashlib.sha256(resolve(name_or_path).read_bytes()).hexdigest()


def load_policy(
    name_or_path: str | Path, fast: bool = False, forward_deadband: float = 0.0
) -> Policy:
    """A shipped name (``"triangulation"``, ``"line"``, ``"circle"``) or a policy file path → :class:`Policy`.

    Training writes ``policy.pt`` in this format beside its resumable ``checkpoint.pt``.
    ``forward_deadband``: see :class:`Policy`.
    """
    path = resolve(name_or_path)
    data = read_checkpoint(path)
    return Policy(
        models_from_checkpoint(data, str(path)),
        data.get("metadata", {}),
        fast=fast,
        forward_deadband=forward_deadband,
    )
