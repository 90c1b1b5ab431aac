"""``python -m bulletform compare A B [C ...]``: set evaluation folders side by side on the starts they share.

Each argument is an ``--out`` folder of ``python -m bulletform evaluate`` (its ``trials.jsonl``),
or ``DIR@CONTROLLER`` to take one controller's rows from a folder holding several (e.g.
``reports/extended@expert``). Rows pair up by task, team size, seed, duration and hand-over, so
two policies run with the same ``--seed`` and ``--trials`` compare start by start::

    python -m bulletform evaluate --policy triangulation --num-robots 9 --trials 20 --seed 93000 --out /tmp/a
    python -m bulletform evaluate --policy runs/x/policy.pt --num-robots 9 --trials 20 --seed 93000 --out /tmp/b
    python -m bulletform compare /tmp/a /tmp/b

It prints, per group of starts, each start's Ē_g/d* (%), then median, mean ± SD, success@10 %
and the worst start of each source, and for every source after the first how many starts it
ends lower and higher than the first, with an exact two-sided sign test; where there are several
groups, a last section pools every group's starts into one such test.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bulletform.evaluation.compare import Source, compare


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m bulletform compare",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("sources", nargs="+", metavar="DIR[@CONTROLLER]", help="evaluation folders")
    ap.add_argument("--summary-only", action="store_true", help="leave out the per-start table")
    ap.add_argument("--out", type=Path, help="also write the comparison to this markdown file")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        text = compare([Source.parse(s) for s in args.sources], per_start=not args.summary_only)
    except ValueError as err:
        print(f"compare: {err}", file=sys.stderr)
        return 2
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
