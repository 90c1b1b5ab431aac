"""Where does the learned triangulation error come from? (issue 54, part 1)

Closed-loop runs of a triangulation network (LIDAR on) on the scale protocol's starts. At every
control step each mobile robot's action is set beside its teacher's label on the same state
(eq. (7) up to 9 robots, the lattice teacher above: the trainer's ``expert = "switched"``), and
the pairs are binned by the team's E_g/d* at that step: is the network's action error small
against the label where the formation is nearly right? Every 10th step the CNN feature of each
robot (128 numbers, what its neighbours receive) is kept with the robot's nearest neighbour in
its body frame (true geometry); a ridge probe fitted on half of the runs' robots reads that
position back on the other half (perception: how precisely do the features hold geometry?),
next to the modular baseline's detection (``modular.detect_robots``) of the same neighbour.

    python experiments/tri-diagnose/run.py --policy runs/triangulation-chain.pt --out experiments/tri-diagnose/scale.json

Prints the tables that ``docs/experiments.md`` quotes; writes them as JSON to ``--out``.
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np
import torch

import bulletform
from bulletform.modular import detect_robots

BINS = (0.0, 0.01, 0.02, 0.05, 0.10, np.inf)  # E_g/d* bin edges


def body_frame(vec: np.ndarray, heading: float) -> np.ndarray:
    """World vectors ``(..., 2)`` in the frame of a robot facing ``heading`` rad (x forward)."""
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([c * vec[..., 0] + s * vec[..., 1], -s * vec[..., 0] + c * vec[..., 1]], -1)


def run(policy_name: str, n: int, seed: int, duration_s: float, probe_every: int):
    expert = "paper" if n <= 9 else "lattice"
    env = gym.make("bulletform/Formation-v0", num_robots=n, expert=expert)
    policy = bulletform.load_policy(policy_name, fast=True)
    model = policy.model
    obs, info = env.reset(seed=seed)
    steps = int(round(duration_s / env.unwrapped.dt))
    pairs, probe = [], []
    for k in range(steps):
        action = policy.act(obs)
        label = info["expert_action"]
        err = info["formation_error"]
        pairs.append(
            (np.full(n, err), np.linalg.norm(label, axis=1), np.linalg.norm(action - label, axis=1))
        )
        if k % probe_every == 0:
            with torch.no_grad():
                feat = model.encoder(model.maps_tensor(obs["occupancy"])).numpy()
            p, h = info["positions"], info["headings"]
            for i in range(n):
                rel = p - p[i]
                d = np.linalg.norm(rel, axis=1)
                d[i] = np.inf
                j = int(np.argmin(d))
                if d[j] > 4.5:  # outside the 10 m map square's inscribed disc
                    continue
                true = body_frame(rel[j], h[i])
                det = detect_robots(obs["occupancy"][i])
                modular = (
                    det[np.argmin(np.linalg.norm(det - true, axis=1))]
                    if len(det)
                    else np.full(2, np.nan)
                )
                probe.append((feat[i], true, modular, err))
        obs, _, _, _, info = env.step(action)
    env.close()
    return pairs, probe, info["formation_error"]


def action_table(pairs) -> list[dict]:
    err = np.concatenate([p[0] for p in pairs])
    lab = np.concatenate([p[1] for p in pairs])
    gap = np.concatenate([p[2] for p in pairs])
    rows = []
    for lo, hi in zip(BINS, BINS[1:], strict=False):
        m = (err >= lo) & (err < hi)
        if m.sum() == 0:
            continue
        rows.append(
            {
                "bin": f"{100 * lo:g}-{100 * hi:g} %",
                "robot_steps": int(m.sum()),
                "median_label": float(np.median(lab[m])),
                "median_gap": float(np.median(gap[m])),
                "gap_over_label": float(np.median(gap[m]) / max(np.median(lab[m]), 1e-9)),
            }
        )
    return rows


def probe_table(probe, ridge: float = 1e-2) -> dict:
    feats = np.array([p[0] for p in probe])
    true = np.array([p[1] for p in probe])
    modular = np.array([p[2] for p in probe])
    err = np.array([p[3] for p in probe])
    half = len(probe) // 2  # runs are appended in order: first half fits, second tests
    x = np.hstack([feats, np.ones((len(feats), 1))])
    a = x[:half]
    w = np.linalg.solve(a.T @ a + ridge * np.eye(a.shape[1]), a.T @ true[:half])
    pred = x[half:] @ w
    test_true, test_mod = true[half:], modular[half:]
    ok = ~np.isnan(test_mod).any(axis=1)
    near = err[half:] < 0.05
    probe_err = np.linalg.norm(pred - test_true, axis=1)
    mod_err = np.linalg.norm(test_mod - test_true, axis=1)
    return {
        "fit_samples": half,
        "test_samples": len(probe) - half,
        "probe_rmse_cm": float(100 * np.sqrt(np.mean(probe_err**2))),
        "probe_median_cm": float(100 * np.median(probe_err)),
        "probe_median_cm_below_5pct": float(100 * np.median(probe_err[near]))
        if near.any()
        else None,
        "modular_median_cm": float(100 * np.median(mod_err[ok])),
        "modular_range_bias_cm": float(
            100
            * np.median(
                np.linalg.norm(test_mod[ok], axis=1) - np.linalg.norm(test_true[ok], axis=1)
            )
        ),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--policy",
        default="triangulation",
        help="shipped name or policy file (docs/experiments.md quotes the 2026-12-22 default, runs/triangulation-chain.pt: git show d9d0780:bulletform/policy/weights/triangulation.pt)",
    )
    ap.add_argument("--sizes", default="5,9,20", help="team sizes, comma-separated")
    ap.add_argument(
        "--trials", type=int, default=4, help="starts per size (seeds 1000 + 100 N + s)"
    )
    ap.add_argument("--duration", type=float, default=40.0, help="seconds per run")
    ap.add_argument(
        "--probe-every", type=int, default=10, help="control steps between probe samples"
    )
    ap.add_argument("--out", default="", help="JSON file for the tables")
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = {"policy": args.policy, "sizes": {}}
    for n in (int(v) for v in args.sizes.split(",")):
        pairs, probe, finals = [], [], []
        for s in range(args.trials):
            p, q, final = run(args.policy, n, 1000 + 100 * n + s, args.duration, args.probe_every)
            pairs += p
            probe += q
            finals.append(final)
        out["sizes"][n] = {
            "final_error": finals,
            "actions": action_table(pairs),
            "probe": probe_table(probe),
        }
        print(f"N = {n}: final E_g/d* {', '.join(f'{100 * f:.2f} %' for f in finals)}")
        print("  E_g/d* bin | robot-steps | median |u*| | median |u - u*| | ratio")
        for r in out["sizes"][n]["actions"]:
            print(
                f"  {r['bin']:>10} | {r['robot_steps']:>11} | {r['median_label']:.4f} | "
                f"{r['median_gap']:.4f} | {r['gap_over_label']:.2f}"
            )
        print("  probe:", json.dumps(out["sizes"][n]["probe"]))
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
