"""Ship a trained policy (``bulletform ship --run-dir runs/X --name triangulation``, :mod:`bulletform.cli.ship`).

:func:`ship` copies the run's ``policy.pt`` into ``bulletform/policy/weights/<name>.pt`` and writes
``<name>.train.json`` beside it: config, episodes, wall time, data-set size, final loss and the
run's in-training evaluations. Refuses a policy trained for another task.

Several sources make an *ensemble* (the members' actions are averaged): ``--member`` names an
already shipped policy or a policy file with its ``<stem>.train.json`` beside it, ``--run-dir``
a training run; members are ordered ``--member`` first, then ``--run-dir``, each in the order
given. ``<name>.train.json`` then holds ``{"ensemble": ..., "members": [summary, ...]}``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import torch

from bulletform.policy.checkpoint import (
    SHIPPED,
    WEIGHTS_DIR,
    read_checkpoint,
    resolve,
    save_ensemble,
)


def run_summary(run: Path) -> dict:
    """The training summary of a run directory (config, episodes, times, loss, evaluations, and
    for a warm start the weights it started from: ``init_policy.json``, source and SHA-256)."""
    ckpt = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=True)
    history = json.loads(ckpt["history"])
    summary = (
        json.loads((run / "train_summary.json").read_text())
        if (run / "train_summary.json").exists()
        else {}
    )
    return {
        "run_dir": str(run),
        "config": ckpt["train_config"],
        "episodes_done": ckpt["episode"],
        "dataset_records": ckpt["dataset_count"],
        "final_loss": history[-1]["loss"] if history else None,
        "collect_s": sum(h["collect_s"] for h in history),
        "update_s": sum(h["update_s"] for h in history),
        "invocations": summary.get("invocations", []),
        "total_wall_s": summary.get("total_wall_s"),
        "init_policy": (
            json.loads((run / "init_policy.json").read_text())
            if (run / "init_policy.json").is_file()
            else None
        ),
        "evaluations": [{"episode": h["episode"], **h["eval"]} for h in history if h.get("eval")],
        "history": [
            {
                k: h[k]
                for k in ("episode", "beta", "loss", "length_s", "formation_error", "learner_share")
            }
            for h in history
        ],
    }


def _sources(run_dirs: list | tuple, members: list | tuple) -> list[tuple[str, dict, list[dict]]]:
    """``(label, policy dict, [training summary per network])`` for every source, in member order."""
    out = []
    for name in members:
        path = resolve(name)
        summary_path = path.with_name(path.stem + ".train.json")
        if not summary_path.is_file():
            raise SystemExit(f"error: --member {name}: no training summary {summary_path}")
        summary = json.loads(summary_path.read_text())
        out.append((str(name), read_checkpoint(path), summary.get("members", [summary])))
    for run in map(Path, run_dirs):
        out.append((str(run), read_checkpoint(run / "policy.pt"), [run_summary(run)]))
    return out


def ship(name: str, run_dirs: list | tuple = (), members: list | tuple = ()) -> Path:
    """Ship ``run_dirs`` (training runs) and ``members`` (shipped names or policy files) as
    ``name``: one source is copied as it is, several become an ensemble. Returns the file."""
    if name not in SHIPPED:
        raise SystemExit(f"error: no shipped name {name!r}; names: {', '.join(SHIPPED)}")
    if not run_dirs and not members:
        raise SystemExit("error: give at least one --run-dir or --member")
    sources = _sources(run_dirs, members)  # read everything before anything is written
    for label, data, _ in sources:
        task = data.get("metadata", {}).get("task")
        if task != SHIPPED[name]:
            raise SystemExit(f"error: {label} was trained for {task!r}, not {SHIPPED[name]!r}")
    env_kwargs = {  # the default landmark body is written out, so {} and the default agree
        json.dumps(
            {"landmark_body": "robot", **(d.get("metadata", {}).get("env_kwargs") or {})},
            sort_keys=True,
        )
        for _, d, _ in sources
    }
    if len(env_kwargs) > 1:
        raise SystemExit(f"error: the sources were trained in different environments: {env_kwargs}")
    WEIGHTS_DIR.mkdir(parents=True, exist_ok=True)
    target = WEIGHTS_DIR / f"{name}.pt"
    summaries = [s for _, _, ss in sources for s in ss]
    if len(sources) == 1:  # one file: copied as it is, with its summary
        source = Path(run_dirs[0]) / "policy.pt" if run_dirs else resolve(members[0])
        if source.resolve() != target.resolve():
            shutil.copyfile(source, target)
        ensemble = sources[0][1].get("metadata", {}).get("ensemble")  # a shipped ensemble's text
        info = summaries[0] if len(summaries) == 1 else {"ensemble": ensemble, "members": summaries}
    else:
        members = [m for _, d, _ in sources for m in d.get("members", [d])]  # networks, in order
        metadata = {
            "task": SHIPPED[name],
            "env_kwargs": json.loads(env_kwargs.pop()),
            "ensemble": f"mean of the actions of {len(members)} networks",
            "sources": [label for label, _, _ in sources],
        }
        save_ensemble(target, members, metadata)
        info = {"ensemble": metadata["ensemble"], "members": summaries}
    (WEIGHTS_DIR / f"{name}.train.json").write_text(json.dumps(info, indent=1))
    print(f"shipped {', '.join(label for label, _, _ in sources)} as {target}")
    return target
