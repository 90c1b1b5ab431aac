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
import warnings
from pathlib import Path

import torch

from bulletform.policy.model import FormationPolicy, PolicyConfig
from bulletform.policy.runtime import (  # noqa: F401  (load_policy's type; re-exported)
    Policy,
    check_deadband,
    check_smoothing,
)

FORMAT = "bulletform-policy"
VERSION = 1
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
SHIPPED = {  # shipped name -> its task
    "triangulation": "triangulation",  # the default: team sizes 4-20 and faults in training
    "triangulation-paper": "triangulation",  # the paper's recipe: 5 robots (make train)
    "line": "line",
    "circle": "circle",
}  # a second network of a task ships under another name with the same task
# former shipped names: the network each now loads, and why (a warning says so)
ALIASES = {
    "triangulation-scale": (
        "triangulation",
        "retired 2026-12-24 (its weights, the default 'triangulation' from 2026-12-22, are in "
        "git history at commit d9d0780); the default is now train/triangulation.toml's network",
    ),
    "triangulation-robust": (
        "triangulation",
        "retired (its weights are in git history at commit de1e47b); the default "
        "'triangulation' was trained under the same faults",
    ),
}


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


def mean_weights(state_dicts: list[dict]) -> dict:
    """The element-wise mean of networks' state dicts of one architecture (BatchNorm running
    statistics averaged alike; integer tensors, its ``num_batches_tracked``, the largest)."""
    if len(state_dicts) < 2:
        raise ValueError(f"a weight average needs at least 2 networks, got {len(state_dicts)}")
    if any(set(s) != set(state_dicts[0]) for s in state_dicts):
        raise ValueError("a weight average needs networks of one architecture (keys differ)")
    mean = {}
    for key, first in state_dicts[0].items():
        stacked = torch.stack([s[key] for s in state_dicts])
        mean[key] = stacked.mean(0) if first.is_floating_point() else stacked.max(0).values
    return mean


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


def resolve(name_or_path: str | Path) -> Path:
    """A shipped name, a former one (:data:`ALIASES`: warns, then the network it maps to) or a
    file path -> the policy file."""
    if str(name_or_path) in ALIASES and not Path(name_or_path).is_file():
        target, why = ALIASES[str(name_or_path)]
        warnings.warn(
            f"policy name {str(name_or_path)!r} is a former name: {why}; loading {target!r}",
            FutureWarning,
            stacklevel=3,
        )
        name_or_path = target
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
    name_or_path: str | Path,
    fast: bool = False,
    forward_deadband: float = 0.0,
    action_smoothing: float = 0.0,
) -> Policy:
    """A shipped name (``"triangulation"``, ``"line"``, ``"circle"``) or a policy file path → :class:`Policy`.

    Training writes ``policy.pt`` in this format beside its resumable ``checkpoint.pt``.
    ``forward_deadband``, ``action_smoothing``: output stages, see :class:`Policy`.
    """
    path = resolve(name_or_path)
    data = read_checkpoint(path)
    return Policy(
        models_from_checkpoint(data, str(path)),
        data.get("metadata", {}),
        fast=fast,
        forward_deadband=forward_deadband,
        action_smoothing=action_smoothing,
    )
