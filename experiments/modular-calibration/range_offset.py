"""Calibrate the modular baseline's range-dependent centre offset (``modular.RANGE_OFFSETS``).

One P3-DX at random bearings and headings, at ranges 0.6-4.6 m from the observer, LIDAR at the
env's default range noise (0.03 m): how far beyond the centroid of its map cells, along the line
of sight, its true centre lies, binned by the centroid's own range (what a robot measures).
Prints the table as a Python literal (bin centre m, mean offset m), then each bin's count and SD.

    python experiments/modular-calibration/range_offset.py
"""

from __future__ import annotations

import numpy as np

from bulletform.envs.formation import FormationEnv
from bulletform.modular import MERGE_RADIUS_M, cell_centres

BIN_M = 0.1


def body_frame(positions, headings, i):
    c, s = np.cos(headings[i]), np.sin(headings[i])
    return (positions - positions[i]) @ np.array([[c, -s], [s, c]])


def main(poses_per_range: int = 30) -> None:
    env = FormationEnv(num_robots=2)
    rng = np.random.default_rng(2026_12_23)
    rows = []
    for r in np.arange(0.6, 4.65, 0.1):
        for _ in range(poses_per_range):
            a = rng.uniform(-np.pi, np.pi)
            pos = np.array([[0.0, 0.0], [r * np.cos(a), r * np.sin(a)]])
            head = np.array([0.0, rng.uniform(0, 2 * np.pi)])
            obs, info = env.reset(
                seed=int(rng.integers(2**31)), options={"positions": pos, "headings": head}
            )
            ii, jj = np.nonzero(np.asarray(obs["occupancy"][0]))
            if len(ii) == 0:
                continue
            pts = cell_centres(ii, jj)
            truth = body_frame(info["positions"], info["headings"], 0)[1]
            pts = pts[np.linalg.norm(pts - truth, axis=1) < 0.5 + MERGE_RADIUS_M]
            centroid = pts.mean(0)
            u = centroid / np.linalg.norm(centroid)
            rows.append((np.linalg.norm(centroid), (truth - centroid) @ u))
    env.close()
    rows = np.array(rows)
    centres = np.round(np.arange(0.5, 4.75, BIN_M), 2)
    table, stats = [], []
    for c in centres:
        m = np.abs(rows[:, 0] - c) <= BIN_M / 2
        if m.sum() >= 5:
            table.append((float(c), round(float(rows[m, 1].mean()), 3)))
            stats.append((float(c), int(m.sum()), float(rows[m, 1].std())))
    print("RANGE_OFFSETS = (")
    for c, o in table:
        print(f"    ({c:.1f}, {o:.3f}),")
    print(")")
    for c, k, sd in stats:
        print(f"# {c:.1f} m: {k} poses, SD {100 * sd:.1f} cm")


if __name__ == "__main__":
    main()
