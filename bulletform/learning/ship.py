"""``python -m bulletform.learning.ship --run-dir runs/X --name triangulation``: ship a trained policy.

Copies the run's ``policy.pt`` into ``bulletform/policy/weights/<name>.pt`` and writes
``<name>.train.json`` beside it: config, episodes, wall time, data-set size, final loss and the
run's in-training evaluations. Refuses a policy trained for another task.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import torch

from bulletform.policy.checkpoint import SHIPPED, WEIGHTS_DIR, read_checkpoint


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bulletform.learning.ship", description=__doc__)
    ap.add_argument("--run-dir", required=True)
    ap.add_argument("--name", required=True, choices=SHIPPED)
    args = ap.parse_args(argv)
    run = Path(args.run_dir)
    data = read_checkpoint(run / "policy.pt")
    task = data["metadata"].get("task")
    if task != args.name:
        raise SystemExit(f"error: {run}/policy.pt was trained for {task!r}, not {args.name!r}")
    ckpt = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=True)
    history = json.loads(ckpt["history"])
    summary = (
        json.loads((run / "train_summary.json").read_text())
        if (run / "train_summary.json").exists()
        else {}
    )
    info = {
        "run_dir": str(run),
        "config": ckpt["train_config"],
        "episodes_done": ckpt["episode"],
        "dataset_records": ckpt["dataset_count"],
        "final_loss": history[-1]["loss"] if history else None,
        "collect_s": sum(h["collect_s"] for h in history),
        "update_s": sum(h["update_s"] for h in history),
        "sessions": summary.get("sessions", []),
        "total_wall_s": summary.get("total_wall_s"),
        "evaluations": [{"episode": h["episode"], **h["eval"]} for h in history if h.get("eval")],
        "history": [
            {
                k: h[k]
                for k in ("episode", "beta", "loss", "length_s", "formation_error", "learner_share")
            }
            for h in history
        ],
    }
    WEIGHTS_DIR.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run / "policy.pt", WEIGHTS_DIR / f"{args.name}.pt")
    (WEIGHTS_DIR / f"{args.name}.train.json").write_text(json.dumps(info, indent=1))
    print(
        f"shipped {run}/policy.pt as {WEIGHTS_DIR / (args.name + '.pt')} ({ckpt['episode']} episodes)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
