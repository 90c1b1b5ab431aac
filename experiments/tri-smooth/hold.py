"""The hold row (an exact triangulation, 30 s) for a network with the command filter.

A scale protocol's controllers take no output stages, so this builds the hold block's trials
with the protocol's own builder (``[[blocks]] start = "lattice"``, ``base_seed = 1000``), sets
``Policy(action_smoothing=A)`` on every one, and runs them through the evaluator
(``trials.jsonl`` rows that ``python -m bulletform compare`` pairs with a report's hold rows):

    python experiments/tri-smooth/hold.py --smoothing 0.8 --out experiments/tri-smooth/report-a0.8-hold
"""

from __future__ import annotations

import argparse
import statistics
from dataclasses import replace
from pathlib import Path

from bulletform.evaluation.protocol import Trial, check_policies, run_trials
from bulletform.evaluation.scale import build_scale_trials


def hold_trials(
    policy: str, smoothing: float, sizes: list[int], trials: int, duration_s: float
) -> list[Trial]:
    """The hold block's trials of ``policy`` with the command filter ``smoothing``."""
    block = {"sizes": sizes, "trials": trials, "duration_s": duration_s, "start": "lattice"}
    cfg = {"controllers": [policy], "record_first": False, "blocks": [block]}
    return [replace(t, action_smoothing=smoothing) for t in build_scale_trials(cfg)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default="triangulation", help="shipped name or .pt path")
    ap.add_argument("--smoothing", type=float, required=True, help="A of the filter, in [0, 1)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[5, 9, 20])
    ap.add_argument("--trials", type=int, default=5, help="starts per team size")
    ap.add_argument("--duration", type=float, default=30.0, help="seconds per trial")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--resume", action="store_true")
    args = ap.parse_args()
    if not 0.0 < args.smoothing < 1.0:
        ap.error(f"--smoothing must be in (0, 1), got {args.smoothing}")
    trials = hold_trials(args.policy, args.smoothing, args.sizes, args.trials, args.duration)
    check_policies(trials)
    rows = run_trials(trials, args.out, args.workers, resume=args.resume)
    for n in args.sizes:
        errs = [100 * r["group_error"] for r in rows if r["num_robots"] == n]
        print(f"N = {n}: median {statistics.median(errs):.2f} % over {len(errs)} starts")


if __name__ == "__main__":
    main()
