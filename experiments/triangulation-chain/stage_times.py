"""Where a staged trainer run's time went: per stage of its config, the episodes done, the
seconds spent collecting (simulator, LIDAR, teacher, policy in the loop) and updating (the
learner's mini-batch steps), the snapshots it added, and the run's invocations' wall time,
from the run directory's checkpoint (history and config) and train summary (no simulator).

    python experiments/triangulation-chain/stage_times.py runs/triangulation
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("run_dir", type=Path)
    args = ap.parse_args()
    ckpt = torch.load(args.run_dir / "checkpoint.pt", weights_only=False, map_location="cpu")
    config = ckpt["train_config"]  # the settings in force at the last checkpoint
    history = json.loads(ckpt["history"])
    starts = [1] + [s["start"] for s in config.get("stages", [])]
    ends = starts[1:] + [config["episodes"] + 1]
    print("| stage | episodes | done | collect s | update s | snapshots | mean team size |")
    print("|---|---|---|---|---|---|---|")
    total = {"collect": 0.0, "update": 0.0, "samples": 0}
    for k, (a, b) in enumerate(zip(starts, ends, strict=True), start=1):
        rows = [h for h in history if a <= h["episode"] < b]
        collect = sum(h["collect_s"] for h in rows)
        update = sum(h["update_s"] for h in rows)
        samples = sum(h["samples"] for h in rows)
        size = sum(h["num_robots"] for h in rows) / max(len(rows), 1)
        total["collect"] += collect
        total["update"] += update
        total["samples"] += samples
        print(
            f"| {k} | {a}-{b - 1} | {len(rows)} | {collect:.0f} | {update:.0f} | {samples} | {size:.1f} |"
        )
    print(
        f"| all | 1-{config['episodes']} | {len(history)} | {total['collect']:.0f} | {total['update']:.0f} | {total['samples']} | |"
    )
    summary_path = args.run_dir / "train_summary.json"
    if summary_path.is_file():
        summary = json.loads(summary_path.read_text())
        for inv in summary.get("invocations", []):
            print(
                f"invocation: up to episode {inv.get('episodes')}, loop {inv.get('train_loop_wall_s', 0):.0f} s, "
                f"data set {inv.get('dataset_records')} records / {inv.get('dataset_mb', 0):.0f} MB, "
                f"peak RSS {inv.get('peak_rss_mb', 0):.0f} MB, interrupted {inv.get('interrupted')}"
            )
        print(f"total wall {summary.get('total_wall_s', 0):.0f} s")


if __name__ == "__main__":
    main()
