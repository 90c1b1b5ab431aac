"""Line starts that leave a robot with no other robot in its map: how do the line policies do?

The paper's problem statement (section 3, "starting from any initial positions that there's at
least one robot within the neighborhood of each robot") excludes such starts; the paper's random
start (a 5 m disc, docs/design.md) does not. This script finds the first ``--count`` seeds from
``--first-seed`` whose line start puts some mobile robot's 10 m x 10 m egocentric map square
around no other robot (landmarks included; `occupancy.in_map`), and runs each controller on them (60 s).

    python experiments/line-isolated/run.py --out experiments/line-isolated/report/ line /tmp/old_line.pt expert
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from gymnasium.utils import seeding

from bulletform.constants import MIN_START_SEPARATION_M, START_RADIUS_M
from bulletform.envs.starts import sample_start
from bulletform.evaluation.protocol import Trial, run_trials
from bulletform.occupancy import blind_robots as occupancy_blind_robots
from bulletform.tasks import Line

LANDMARKS = Line().landmarks  # (2, 2) m, those of LineFormation-v0
NUM_MOBILE = Line().num_mobile


def line_start(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The start ``LineFormation-v0.reset(seed=seed)`` draws: positions (7, 2) m, headings (7,) rad."""
    rng, _ = seeding.np_random(seed)
    mobile = sample_start(rng, NUM_MOBILE, START_RADIUS_M, MIN_START_SEPARATION_M, fixed=LANDMARKS)
    pos = np.concatenate([mobile, LANDMARKS])
    return pos, rng.uniform(0.0, 2 * np.pi, len(pos))


def blind_robots(pos: np.ndarray, head: np.ndarray) -> list[int]:
    """Mobile robots whose map square (:func:`~bulletform.occupancy.in_map`) holds no other robot."""
    return [int(i) for i in occupancy_blind_robots(pos, head, np.arange(len(pos)) >= NUM_MOBILE)]


def facing_away(pos: np.ndarray, head: np.ndarray, i: int, within_deg: float = 60.0) -> bool:
    """Robot ``i`` heads within ``within_deg`` of straight away from the other mobile robots' centroid."""
    others = [j for j in range(NUM_MOBILE) if j != i]
    away = pos[i] - pos[others].mean(axis=0)
    diff = np.angle(np.exp(1j * (head[i] - np.arctan2(away[1], away[0]))))
    return bool(abs(np.degrees(diff)) <= within_deg)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("controllers", nargs="+", help="'expert', shipped names or policy paths")
    ap.add_argument("--first-seed", type=int, default=60_000)
    ap.add_argument("--count", type=int, default=10)
    ap.add_argument("--scan", type=int, default=2_000, help="seeds to look through for the rate")
    ap.add_argument("--out", type=Path, default=Path("experiments/line-isolated/report/"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--away", action="store_true", help="only starts whose blind robot faces away from the team"
    )
    args = ap.parse_args()
    seeds, blind = [], 0
    for seed in range(args.first_seed, args.first_seed + args.scan):
        pos, head = line_start(seed)
        b = blind_robots(pos, head)
        if args.away:
            b = [i for i in b if facing_away(pos, head, i)]
        blind += bool(b)
        if b and len(seeds) < args.count:
            seeds.append(seed)
    print(
        f"{blind} of {args.scan} line starts ({100 * blind / args.scan:.2f} %) leave a robot blind"
        + (" facing away" if args.away else "")
    )
    print("seeds:", seeds)
    trials = [Trial("shapes", "line", c, None, s, 60.0) for c in args.controllers for s in seeds]
    run_trials(trials, args.out, args.workers, resume=True)


if __name__ == "__main__":
    main()
