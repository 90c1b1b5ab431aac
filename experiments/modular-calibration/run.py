"""Calibrate ``bulletform.modular.CENTRE_OFFSET_M`` and measure the baseline's estimation error.

Part 1: one P3-DX at 60 random poses 0.8-4.5 m from the observer, clean LIDAR: how far beyond
the centroid of its map cells (along the line of sight) its true centre lies.
Part 2: ``detect_robots`` on every robot's map of 20 random env starts of 9 robots (seeds
0-19, clean LIDAR): error of each robot's nearest estimate, robots missed (no estimate within
0.4 m: occluded or merged), estimates matching no robot.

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


if __name__ == "__main__":
    main()
