"""How precisely do a triangulation network's CNN features hold its neighbours' positions?

Random env starts (no stepping: diverse scenes) of N robots; for every robot with another robot
within 4.5 m, its CNN feature (the 128 numbers it sends its neighbours) and, in its body frame,
the nearest robot's position (x, y) and range. Probes fitted on the first half of the starts,
scored on the other half: ridge regression (linear) and a small MLP (128-64-3, Adam, 300
epochs), against the modular baseline's detection of the same robot (``modular.detect_robots``)
and against predicting the fit half's mean.

    python experiments/tri-diagnose/probe.py --policy runs/triangulation-chain.pt --starts 300
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np
import torch

import bulletform
from bulletform.modular import detect_robots


def samples(policy_name: str, n: int, starts: int, seed0: int):
    env = gym.make("bulletform/Formation-v0", num_robots=n)
    model = bulletform.load_policy(policy_name).model
    feats, targets, modular, start_of = [], [], [], []
    for s in range(starts):
        obs, info = env.reset(seed=seed0 + s)
        with torch.no_grad():
            f = model.encoder(model.maps_tensor(obs["occupancy"])).numpy()
        p, h = info["positions"], info["headings"]
        for i in range(n):
            rel = p - p[i]
            d = np.linalg.norm(rel, axis=1)
            d[i] = np.inf
            j = int(np.argmin(d))
            if d[j] > 4.5:
                continue
            c, sn = np.cos(h[i]), np.sin(h[i])
            true = np.array([c * rel[j, 0] + sn * rel[j, 1], -sn * rel[j, 0] + c * rel[j, 1]])
            det = detect_robots(obs["occupancy"][i])
            est = (
                det[np.argmin(np.linalg.norm(det - true, axis=1))]
                if len(det)
                else np.full(2, np.nan)
            )
            feats.append(f[i])
            targets.append([true[0], true[1], d[j]])
            modular.append([est[0], est[1], np.linalg.norm(est)])
            start_of.append(s)
    env.close()
    return np.array(feats), np.array(targets), np.array(modular), np.array(start_of)


def scores(pred: np.ndarray, true: np.ndarray) -> dict:
    ok = ~np.isnan(pred).any(axis=1)
    pos = np.linalg.norm(pred[ok, :2] - true[ok, :2], axis=1)
    rng = np.abs(pred[ok, 2] - true[ok, 2])
    return {
        "position_median_cm": 100 * float(np.median(pos)),
        "range_median_cm": 100 * float(np.median(rng)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default="triangulation", help="shipped name or policy file")
    ap.add_argument("--num-robots", type=int, default=5)
    ap.add_argument("--starts", type=int, default=300)
    ap.add_argument("--seed", type=int, default=70_000)
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    x, y, mod, start = samples(args.policy, args.num_robots, args.starts, args.seed)
    fit, test = start < args.starts // 2, start >= args.starts // 2
    mu, sd = x[fit].mean(0), x[fit].std(0) + 1e-6
    z = (x - mu) / sd
    a = np.hstack([z, np.ones((len(z), 1))])
    w = np.linalg.solve(a[fit].T @ a[fit] + 1.0 * np.eye(a.shape[1]), a[fit].T @ y[fit])
    mlp = torch.nn.Sequential(
        torch.nn.Linear(z.shape[1], 64), torch.nn.ReLU(), torch.nn.Linear(64, 3)
    )
    opt = torch.optim.Adam(mlp.parameters(), lr=3e-3, weight_decay=1e-4)
    zt, yt = torch.tensor(z[fit], dtype=torch.float32), torch.tensor(y[fit], dtype=torch.float32)
    for _ in range(300):
        opt.zero_grad()
        loss = torch.nn.functional.mse_loss(mlp(zt), yt)
        loss.backward()
        opt.step()
    with torch.no_grad():
        mlp_pred = mlp(torch.tensor(z[test], dtype=torch.float32)).numpy()
    out = {
        "policy": args.policy,
        "num_robots": args.num_robots,
        "fit_samples": int(fit.sum()),
        "test_samples": int(test.sum()),
        "mean_of_fit": scores(np.repeat(y[fit].mean(0, keepdims=True), test.sum(), 0), y[test]),
        "linear_probe": scores(a[test] @ w, y[test]),
        "mlp_probe": scores(mlp_pred, y[test]),
        "modular_detection": scores(mod[test], y[test]),
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
