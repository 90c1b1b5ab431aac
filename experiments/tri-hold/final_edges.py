"""Where a triangulation error sits: the Gabriel edges of each trial's final positions.

For the closest lever network (experiments/tri-hold/report-scale-updates/) and the rows of
reports/scale (eq. (7), the lattice teacher, the default network) on the same starts, the
median over a size's trials of: the final E_g/d*, the mean Gabriel edge, the edges' SD, the
worst |d - d*| and the number of edges off by more than 10 cm. A formation with a lattice defect
(a robot with five or seven neighbours) has edges 0.2-0.5 m off; an imprecise one has all
edges within a few cm. Prints a markdown table; no simulator needed.

    python experiments/tri-hold/final_edges.py
"""

import json
from pathlib import Path

import numpy as np

from bulletform.graph import gabriel_edges

ROOT = Path(__file__).resolve().parents[2]
D_STAR = 2.0  # m


def rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def edge_stats(trials: list[dict]) -> np.ndarray:
    """Per trial: final E_g/d* (%), mean edge (m), edge SD (m), worst |d - d*| (m), edges off > 0.1 m."""
    out = []
    for r in trials:
        p = np.asarray(r["final_positions"], dtype=float)[:, :2]
        e = gabriel_edges(p)
        d = np.linalg.norm(p[e[:, 0]] - p[e[:, 1]], axis=1)
        dev = np.abs(d - D_STAR)
        out.append((100 * r["final_error"], d.mean(), d.std(), dev.max(), (dev > 0.1).sum()))
    return np.asarray(out)


def main() -> None:
    lever = rows(ROOT / "experiments/tri-hold/report-scale-updates/trials.jsonl")
    scale = rows(ROOT / "reports/scale/trials.jsonl")
    who = [
        ("lever network", lever, None, None),
        ("eq. (7)", scale, "expert", "paper"),
        ("lattice teacher", scale, "expert", "lattice"),
        ("default", scale, "triangulation", None),
    ]
    print(
        "| N | start | controller | final E_g/d* % | mean edge m | edge SD m | worst abs(d - d*) m | edges off > 10 cm |"
    )
    print("|---|---|---|---|---|---|---|---|")
    sizes = sorted({r["num_robots"] for r in lever})
    for n in sizes:
        for hold in (False, True):
            for name, src, controller, expert in who:
                trials = [
                    r
                    for r in src
                    if r["num_robots"] == n
                    and (r.get("start") == "lattice" or r["duration_s"] == 30.0) == hold
                    and (controller is None or r["controller"] == controller)
                    and (expert is None or r["expert"] == expert)
                ]
                if not trials:
                    continue
                m = np.median(edge_stats(trials), axis=0)
                start = f"{'hold' if hold else 'random'} ({len(trials)})"
                print(
                    f"| {n} | {start} | {name} | {m[0]:.2f} | {m[1]:.3f} | {m[2]:.3f} | {m[3]:.3f} | {m[4]:.0f} |"
                )


if __name__ == "__main__":
    main()
