"""``bulletform ship``: copy a trained run's policy (or an ensemble of several) into the package.

The work is :func:`bulletform.learning.ship.ship`; see its module for what is written.
"""

from __future__ import annotations

import argparse
import sys

from bulletform.learning import ship as _ship
from bulletform.policy.checkpoint import SHIPPED


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m bulletform ship",
        description=_ship.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--run-dir", action="append", default=[], help="training run (repeatable)")
    ap.add_argument(
        "--member",
        action="append",
        default=[],
        help="shipped name or policy file with its .train.json beside it (repeatable; ensembles)",
    )
    ap.add_argument("--name", required=True, choices=SHIPPED)
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if not args.run_dir and not args.member:
        ap.error("give at least one --run-dir or --member")
    _ship.ship(args.name, args.run_dir, args.member)
    return 0


if __name__ == "__main__":
    sys.exit(main())
