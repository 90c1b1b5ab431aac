"""Calibrate ``bulletform.modular.CENTRE_OFFSET_M`` and measure the baseline's estimation error.

Part 1: one P3-DX at 60 random poses 0.8-4.5 m from the observer, clean LIDAR: how far beyond
the centroid of its map cells (along the line of sight) its true centre lies.
Part 2: ``detect_robots`` on every robot's map of 20 random env starts of 9 robots (seeds
0-19, clean LIDAR): error of each robot's nearest estimate, robots missed (no estimate within
0.4 m: occluded or merged), estimates matching no robot.
Part 3: the radial error of ``detect_robots`` (estimate minus truth along the line of sight, so
positive = the neighbour looks farther than it is) against range and LIDAR range noise σ: one
P3-DX at 40 random bearings and headings per range, then the 5 robots of a triangulated patch
with 2 m edges (the formation's own geometry). Why the baseline's error falls as σ grows.

    python experiments/modular-calibration/run.py
"""

from __future__ import annotations

import numpy as np

from bulletform.envs.formation import FormationEnv
from bulletform.modular import cell_centres, detect_robots


def body_frame(positions, headings, i):
    c, s = np.cos(headings[i]), np.sin(headings[i])
    return (positions - positions[i]) @ np.array([[c, -s], [s, c]])


def main() -> None:
    env = FormationEnv(num_robots=2, lidar={"noise_std_m": 0.0})
    rng = np.random.default_rng(0)
    radial, lateral = [], []
    for _ in range(60):
        r, a = rng.uniform(0.8, 4.5), rng.uniform(-np.pi, np.pi)
        pos = np.array([[0.0, 0.0], [r * np.cos(a), r * np.sin(a)]])
        obs, info = env.reset(
            options={"positions": pos, "headings": np.array([0.0, rng.uniform(0, 2 * np.pi)])}
        )
        ii, jj = np.nonzero(np.asarray(obs["occupancy"][0]))
        centroid = cell_centres(ii, jj).mean(0)
        truth = body_frame(info["positions"], info["headings"], 0)[1]
        u = centroid / np.linalg.norm(centroid)
        radial.append((truth - centroid) @ u)
        lateral.append((truth - centroid) @ np.array([-u[1], u[0]]))
    env.close()
    print(
        f"centre beyond the centroid: mean {np.mean(radial):.3f} m, SD {np.std(radial):.3f} m; "
        f"lateral SD {np.std(lateral):.3f} m (60 poses)"
    )
    env = FormationEnv(num_robots=9, lidar={"noise_std_m": 0.0})
    errors, missed, total, extra = [], 0, 0, 0
    for seed in range(20):
        obs, info = env.reset(seed=seed)
        for i in range(9):
            truth = np.delete(body_frame(info["positions"], info["headings"], i), i, 0)
            truth = truth[np.all(np.abs(truth) < 4.9, axis=1)]  # inside the 10 m map
            est = detect_robots(np.asarray(obs["occupancy"][i]))
            total += len(truth)
            if len(est) == 0:
                missed += len(truth)
                continue
            d = np.linalg.norm(truth[:, None] - est[None], axis=-1)
            best = d.min(1)
            missed += int((best > 0.4).sum())
            errors += best[best <= 0.4].tolist()
            extra += int((d.min(0) > 0.4).sum())
    env.close()
    e = np.array(errors)
    print(
        f"9 robots, 20 starts: {total} robots in some map, {missed} missed, {extra} estimates "
        f"matching none; error median {np.median(e):.3f} m, 90th percentile "
        f"{np.percentile(e, 90):.3f} m, max {e.max():.3f} m"
    )

    bias_against_noise()


def radial_errors(env, rng, draw_positions, tries: int) -> list[float]:
    """Radial errors (m) of every robot's nearest estimate within 0.4 m of each other robot, over
    ``tries`` resets at ``draw_positions(rng)`` with random headings."""
    out = []
    for t in range(tries):
        n = env.num_robots
        head = rng.uniform(0, 2 * np.pi, n)
        obs, info = env.reset(seed=t, options={"positions": draw_positions(rng), "headings": head})
        for i in range(n):
            truth = np.delete(body_frame(info["positions"], info["headings"], i), i, 0)
            est = detect_robots(np.asarray(obs["occupancy"][i]))
            if len(est) == 0:
                continue
            for p in truth:
                e = est[np.linalg.norm(est - p, axis=1).argmin()] - p
                if np.linalg.norm(e) < 0.4:
                    out.append(float(e @ p / np.linalg.norm(p)))
    return out


def pair_at(r: float):
    """Two robots: the observer at the origin, the other ``r`` m away at a random bearing."""

    def draw(rng) -> np.ndarray:
        a = rng.uniform(-np.pi, np.pi)
        return np.array([[0.0, 0.0], [r * np.cos(a), r * np.sin(a)]])

    return draw


PATCH = np.array([[0, 0], [2, 0], [1, np.sqrt(3)], [3, np.sqrt(3)], [-1, np.sqrt(3)]])
"""five robots on a triangular lattice of 2 m edges"""


def patch(rng) -> np.ndarray:
    """:data:`PATCH`, each robot moved by N(0, 5 cm)."""
    return PATCH + rng.normal(0.0, 0.05, PATCH.shape)


def bias_against_noise() -> None:
    ranges = [1.0, 1.5, 2.0, 2.5, 3.0, 4.0]
    print("mean radial error, cm (+ = looks farther):")
    print("| σ m | " + " | ".join(f"{r} m" for r in ranges) + " | 2 m patch of 5 |")
    print("|---" * (len(ranges) + 2) + "|")
    for sigma in [0.0, 0.03, 0.1, 0.2]:
        cells = []
        env = FormationEnv(num_robots=2, lidar={"noise_std_m": sigma})
        for r in ranges:
            cells.append(np.mean(radial_errors(env, np.random.default_rng(1), pair_at(r), 40)))
        env.close()
        env = FormationEnv(num_robots=5, lidar={"noise_std_m": sigma})
        cells.append(np.mean(radial_errors(env, np.random.default_rng(1), patch, 10)))
        env.close()
        print(f"| {sigma} | " + " | ".join(f"{100 * c:+.1f}" for c in cells) + " |")


if __name__ == "__main__":
    main()
