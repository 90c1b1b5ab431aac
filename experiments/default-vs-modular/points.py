"""Issue 54's robustness bounds, point by point, from a robustness report's ``trials.jsonl``: the
default network against the modular baseline on the same starts at every impairment point, and
the network against its own clean median (the default env, no impairments).

For each team size and point: each controller's median Ē_g/d* and success@10 %, the network's
ratio to its clean median, and how many starts the network ends lower and higher than the
baseline, with compare's exact two-sided sign test (ties left out). Markdown on stdout:

    python experiments/default-vs-modular/points.py reports/robustness
"""

from __future__ import annotations

import argparse
import json
import statistics
from collections import defaultdict
from pathlib import Path

from bulletform.evaluation.compare import sign_test


def label(impairments: str | dict | None) -> str:
    """A point's name from its impairments (a row holds them as JSON; "clean" for none)."""
    if isinstance(impairments, str):
        impairments = json.loads(impairments) if impairments else None
    if not impairments:
        return "clean"
    return ", ".join(f"{k} = {json.dumps(v, sort_keys=True)}" for k, v in impairments.items())


def table(rows: list[dict], network: str, baseline: str, n: int) -> str:
    by = defaultdict(dict)  # point -> controller -> seed -> row
    for r in rows:
        if r["num_robots"] == n and r["controller"] in (network, baseline):
            by[label(r.get("impairments"))].setdefault(r["controller"], {})[r["seed"]] = r
    clean = statistics.median(r["group_error"] for r in by["clean"][network].values())
    out = [
        f"| N = {n} | `{network}` | × its clean | `{baseline}` | network lower on | p |",
        "|---|---|---|---|---|---|",
    ]
    for point in sorted(by, key=lambda p: (p != "clean", p)):
        a, b = by[point].get(baseline, {}), by[point].get(network, {})
        seeds = sorted(set(a) & set(b))
        if not seeds:
            continue
        ea = [a[s]["group_error"] for s in seeds]
        eb = [b[s]["group_error"] for s in seeds]
        lower = sum(y < x for x, y in zip(ea, eb, strict=True))
        higher = sum(y > x for x, y in zip(ea, eb, strict=True))
        sa = sum(bool(a[s]["success_10"]) for s in seeds)
        sb = sum(bool(b[s]["success_10"]) for s in seeds)
        mb = statistics.median(eb)
        out.append(
            f"| {point} | {100 * mb:.2f} %, {sb} / {len(seeds)} | ×{mb / clean:.2f} "
            f"| {100 * statistics.median(ea):.2f} %, {sa} / {len(seeds)} "
            f"| {lower} of {len(seeds)} (higher on {higher}) | {sign_test(lower, higher):.3g} |"
        )
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("report", type=Path, help="a robustness report folder (its trials.jsonl)")
    ap.add_argument("--network", default="triangulation")
    ap.add_argument("--baseline", default="modular")
    a = ap.parse_args()
    rows = {}
    for line in (a.report / "trials.jsonl").read_text().splitlines():
        row = json.loads(line)
        rows[row["key"]] = row  # the latest row of each trial
    sizes = sorted({r["num_robots"] for r in rows.values() if r["controller"] == a.network})
    for n in sizes:
        print(table(list(rows.values()), a.network, a.baseline, n) + "\n")


if __name__ == "__main__":
    main()
