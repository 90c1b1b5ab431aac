"""Where eq. (7) stalls, and whether the lattice teacher does: kinematic runs, no simulator.

Each run: the env's random start for N robots and seed (``sample_start`` in a disc of
``start_radius_for(N)``, headings uniform), the teacher's wheel speeds integrated by eq. (1) in
four substeps per 0.05 s control step for ``--duration`` s. Prints per N and teacher the final
E_g/d* (mean over the last 5 s, %) of each seed, how many end above 1 %, and for each such stall
the Gabriel degree of its most-stressed robot (largest sum of |d - d*| over its edges).

    python experiments/teacher-stalls/run.py --sizes 9,12,16,20,30,50 --seeds 10 --teachers paper
    python experiments/teacher-stalls/run.py --sizes 12,20,30,50 --seeds 5 --teachers paper,lattice
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from bulletform.constants import MIN_START_SEPARATION_M
from bulletform.envs.starts import sample_start, start_radius_for
from bulletform.experts import LatticeExpert, TriangulationExpert
from bulletform.graph import gabriel_edges
from bulletform.kinematics import unicycle_step
from bulletform.tasks import Triangulation

DT_S, MAX_WHEEL_SPEED = 0.05, 1.2
TEACHERS = {"paper": TriangulationExpert, "lattice": LatticeExpert}


def run(teacher, n: int, seed: int, duration_s: float) -> tuple[float, np.ndarray]:
    """Final 5 s mean of E_g/d* and the final positions ``(N, 2)`` m."""
    rng = np.random.default_rng(seed)
    p = sample_start(rng, n, start_radius_for(n), MIN_START_SEPARATION_M)
    state = np.column_stack([p, rng.uniform(0, 2 * np.pi, n)])
    task, errors = Triangulation(n), []
    teacher.reset()
    for _ in range(int(round(duration_s / DT_S))):
        edges = gabriel_edges(state[:, :2])
        err = task.formation_error(state[:, :2], edges)
        errors.append(err)
        u = teacher(state[:, :2], state[:, 2], None, err, gabriel=edges) * MAX_WHEEL_SPEED
        for _ in range(4):
            state = unicycle_step(state, u, DT_S / 4)
    return float(np.mean(errors[-int(5 / DT_S) :])), state[:, :2]


def worst_degree(p: np.ndarray, d_star: float = 2.0) -> int:
    """Gabriel degree of the robot whose edges are furthest from d* in sum."""
    e = gabriel_edges(p)
    dev = np.abs(np.linalg.norm(p[e[:, 0]] - p[e[:, 1]], axis=1) - d_star)
    stress = np.zeros(len(p))
    np.add.at(stress, e[:, 0], dev)
    np.add.at(stress, e[:, 1], dev)
    return int(np.bincount(e.ravel(), minlength=len(p))[np.argmax(stress)])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--sizes", default="12,20,50", help="team sizes, comma-separated")
    ap.add_argument("--seeds", type=int, default=5, help="starts per size (seeds 1000, 1001, ...)")
    ap.add_argument("--teachers", default="paper,lattice", help=f"from {sorted(TEACHERS)}")
    ap.add_argument("--duration", type=float, default=120.0, help="seconds per run")
    ap.add_argument("--json", help="also write every run's result here")
    args = ap.parse_args(argv)
    rows = []
    for n in [int(x) for x in args.sizes.split(",")]:
        for name in args.teachers.split(","):
            finals = [run(TEACHERS[name](), n, 1000 + s, args.duration) for s in range(args.seeds)]
            errs = [round(100 * e, 2) for e, _ in finals]
            stalls = [worst_degree(p) for e, p in finals if e > 0.01]
            print(
                f"N={n:3d} {name:8s} final E_g/d* %: {errs}  above 1 %: {len(stalls)}/{len(errs)}"
                f"  degree of the most-stressed robot: {stalls}",
                flush=True,
            )
            rows += [
                dict(n=n, teacher=name, seed=1000 + s, final_error=e)
                for s, e in enumerate(e for e, _ in finals)
            ]
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
