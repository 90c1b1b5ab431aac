"""Per run directory: wall time of its one invocation, and the history's per-episode collection
and update seconds (with ``collect_ahead``: the child's collection time and the trainer's wait).

    python experiments/collect-ahead/summarize.py RUN_DIR ...
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dirs", nargs="+", type=Path)
    args = ap.parse_args()
    print("| run | episodes | wall s | s / episode | collect s | update s | wait s |")
    print("|---|---|---|---|---|---|---|")
    for run in args.run_dirs:
        summary = json.loads((run / "train_summary.json").read_text())
        ckpt = torch.load(run / "checkpoint.pt", weights_only=False, map_location="cpu")
        hist = json.loads(ckpt["history"])
        wall = summary["total_wall_s"]
        collect = sum(h["collect_s"] for h in hist)
        update = sum(h["update_s"] for h in hist)
        wait = sum(h.get("wait_s", h["collect_s"]) for h in hist)
        print(
            f"| {run.name} | {len(hist)} | {wall:.0f} | {wall / len(hist):.1f} | {collect:.0f} "
            f"| {update:.0f} | {wait:.0f} |"
        )


if __name__ == "__main__":
    main()
