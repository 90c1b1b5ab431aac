"""``python -m bulletform train``: DAgger training (paper Algorithm 1) from a TOML config.

Examples::

    python -m bulletform train --config train/paper.toml --run-dir runs/paper
    python -m bulletform train --config train/smoke.toml --run-dir runs/smoke --set episodes=2
    python -m bulletform train --config train/smoke.toml --run-dir runs/smoke --set episodes=4 --resume

A recipe may build on another (``extends = "other.toml"``) and hold a curriculum
(``[[stages]]`` tables with ``start`` and the keys they change): docs/training.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from bulletform.learning.config import TrainConfig, load_config


def build_parser() -> argparse.ArgumentParser:
    docs = TrainConfig.field_docs()
    defaults = TrainConfig().to_dict()
    keys = "\n".join(
        f"  {k:24s} {v} [default: {defaults[k]!r}]" for k, v in docs.items() if k in defaults
    )
    ap = argparse.ArgumentParser(
        prog="python -m bulletform train",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=f"config keys (TOML or --set):\n{keys}",
    )
    ap.add_argument("--config", required=True, help="TOML file under train/ (flat keys, see below)")
    ap.add_argument(
        "--run-dir", required=True, help="where checkpoints, the data set and tensorboard logs go"
    )
    ap.add_argument(
        "--resume", action="store_true", help="continue the run in --run-dir from its checkpoint"
    )
    ap.add_argument(
        "--resume-if-exists",
        action="store_true",
        help="resume when --run-dir holds a checkpoint, else start (used by `make train`)",
    )
    ap.add_argument(
        "--stop-after",
        type=int,
        metavar="EPISODE",
        help="stop once this episode is checkpointed, the config unchanged (to branch a lever "
        "from a copy of the run there; --resume takes the run on to its episodes)",
    )
    ap.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key"
    )
    return ap


def precision_warning(cfg: TrainConfig, has_bf16: bool | None) -> str | None:
    """A warning when ``bf16`` is on and the CPU has no bfloat16 unit (``has_bf16`` False), else None."""
    if cfg.bf16 and has_bf16 is False:
        return (
            "warning: bf16 = true, but this CPU has no bfloat16 unit (no avx512_bf16 or amx_bf16 "
            "flag): torch emulates it, and the CNN runs many times slower than in fp32. "
            "Add --set bf16=false unless you resume a run that used bf16."
        )
    return None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg = load_config(args.config, args.set)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from bulletform.machine import cpu_has_bf16

    warning = precision_warning(cfg, cpu_has_bf16())
    if warning:
        print(warning, file=sys.stderr)
    from bulletform.learning.dagger import CHECKPOINT, DaggerTrainer, peak_rss_mb

    resume = args.resume or (args.resume_if_exists and (Path(args.run_dir) / CHECKPOINT).exists())
    try:
        trainer = DaggerTrainer(cfg, args.run_dir, resume=resume)
    except (ValueError, FileNotFoundError, FileExistsError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        trainer.check_stop_after(args.stop_after)
    except ValueError as exc:
        trainer.close()
        print(f"error: {exc}", file=sys.stderr)
        return 2
    t0 = time.time()
    summary_path = Path(args.run_dir) / "train_summary.json"
    record = json.loads(summary_path.read_text()) if summary_path.exists() else {"invocations": []}
    # this invocation's entry is written now and at every checkpoint, so a run killed outright
    # (SIGKILL, a machine going away) still counts its time up to its last checkpoint
    entry = {"episodes": trainer.episode, "wall_s": 0.0, "finished": False}
    record["invocations"].append(entry)

    def write() -> None:
        record["total_wall_s"] = sum(s["wall_s"] for s in record["invocations"])
        record["config"] = cfg.to_dict()
        tmp = summary_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(record, indent=2))
        tmp.replace(summary_path)

    def checkpointed(episode: int) -> None:
        entry.update(episodes=episode, wall_s=time.time() - t0)
        write()

    write()
    try:
        summary = trainer.train(checkpointed, stop_after=args.stop_after)
    finally:
        trainer.close()
    summary["peak_rss_mb"] = peak_rss_mb()
    summary["wall_s"] = time.time() - t0
    summary["finished"] = True
    entry.clear()
    entry.update(summary)
    write()
    print(json.dumps(summary, indent=2))
    return 130 if summary["interrupted"] else 0


if __name__ == "__main__":
    sys.exit(main())
