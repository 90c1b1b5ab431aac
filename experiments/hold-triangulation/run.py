"""Where a triangulation policy's own equilibrium lies: start 5 robots in an exact triangulation
and let the policy drive them.

The start is three equilateral triangles in a strip (robots at (0, 0), (a, 0), (a/2, a√3/2),
(3a/2, a√3/2), (2a, 0), centred; every Gabriel edge of length a, m), headings drawn by the env
from each seed. After ``--duration`` s of the policy (LIDAR on, the env the policy was trained
with) it prints, per start edge a and seed, the final mean Gabriel edge (m) and E_g/d* (%). A
policy whose equilibrium is d* = 2 m keeps the mean edge near 2 m from a = 2 m; a contracted one
drifts below.

    python experiments/hold-triangulation/run.py --policy triangulation-robust
    python experiments/hold-triangulation/run.py --policy runs/x/policy.pt --edges 1.9,2.0,2.1
"""

from __future__ import annotations

import argparse

import numpy as np

from bulletform.policy.checkpoint import load_policy


def strip_of_triangles(edge_m: float) -> np.ndarray:
    """Five robots in three equilateral triangles of side ``edge_m`` (m), centred: ``(5, 2)``."""
    h = np.sqrt(3.0) / 2.0
    pos = edge_m * np.array([[0.0, 0.0], [1.0, 0.0], [0.5, h], [1.5, h], [2.0, 0.0]])
    return pos - pos.mean(axis=0)


def mean_edge(info: dict) -> float:
    """Mean length (m) of the env's Gabriel edges ``info["edges"]`` at ``info["positions"]``."""
    p, e = np.asarray(info["positions"]), info["edges"].array
    return float(np.linalg.norm(p[e[:, 0]] - p[e[:, 1]], axis=1).mean())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default="triangulation", help="policy file or shipped name")
    ap.add_argument("--edges", default="2.0", help="start edges a in m, comma-separated")
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0..K-1 (headings)")
    ap.add_argument("--duration", type=float, default=30.0, help="seconds of simulated time")
    args = ap.parse_args(argv)
    policy = load_policy(args.policy)
    env = policy.make_env(num_robots=5)
    steps = int(round(args.duration / env.unwrapped.dt))
    for a in (float(x) for x in args.edges.split(",")):
        rows = []
        for seed in range(args.seeds):
            obs, info = env.reset(seed=seed, options={"positions": strip_of_triangles(a)})
            policy.reset()
            for _ in range(steps):
                obs, _, _, _, info = env.step(policy.act(obs))
            rows.append((mean_edge(info), info["formation_error"]))
        edges = ", ".join(f"{m:.3f}" for m, _ in rows)
        errs = ", ".join(f"{100 * e:.2f}" for _, e in rows)
        print(f"{args.policy}: start edge {a:.2f} m -> mean edge {edges} m; E_g/d* {errs} %")
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
