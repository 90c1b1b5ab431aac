"""How does the learned action error near the formation behave in time, and is it shared
between networks? (issue 54, part 1: which output-side levers can help)

Closed-loop runs of ``--policy`` (LIDAR on; held lattice starts and random starts): at every
control step each robot's action error e = u - u* against its teacher's label (eq. (7) up to 9
robots, the lattice teacher above) is kept, and with ``--other`` the second network's action on
the same observation (it does not drive). Printed per run kind and team size, over robots:

- ``rho(L)``: the error's autocorrelation E[e_t . e_t+L] / E[e_t . e_t] at lags of L control
  steps (a constant bias gives 1, white noise 0): how much a low-pass filter on the commands
  could remove;
- ``ma(W)``: the share of the error's power left after a moving mean over W steps (1/W for
  white noise, 1 for a bias);
- ``corr(A,B)``: E[e_A . e_B] / sqrt(E|e_A|^2 E|e_B|^2) of the two networks' errors on the same
  states, and ``ens``: the power of the mean action's error over the driving network's: what
  averaging the two networks' actions keeps of its error, open loop.

    python experiments/tri-diagnose/error_time.py --policy triangulation --other runs/tri-ft-batch64.pt --out experiments/tri-diagnose/error-time.json
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import gymnasium as gym
import numpy as np

import bulletform
from bulletform.lattice import lattice_patch

LAGS = (1, 2, 5, 10, 20, 50)
WINDOWS = (5, 10, 20)


def run(policy, other, n: int, seed: int, duration_s: float, lattice: bool):
    """Per-step errors ``(T, N, 2)`` of the driving policy and (or None) of ``other``, and the
    team's E_g/d* per step."""
    env = gym.make("bulletform/Formation-v0", num_robots=n, expert="paper" if n <= 9 else "lattice")
    base: Any = env.unwrapped
    options = {"positions": lattice_patch(n, base.d_star)} if lattice else None
    obs, info = env.reset(seed=seed, options=options)
    policy.reset()
    if other is not None:
        other.reset()
    e_a, e_b, err = [], [], []
    for _ in range(int(round(duration_s / base.dt))):
        action = policy.act(obs)
        label = np.asarray(info["expert_action"], dtype=float)
        e_a.append(action - label)
        if other is not None:
            e_b.append(other.act(obs) - label)
        err.append(info["formation_error"])
        obs, _, _, _, info = env.step(action)
    env.close()
    return np.array(e_a), (np.array(e_b) if other is not None else None), np.array(err)


def stats(runs: list, skip_steps: int) -> dict:
    """The autocorrelation, moving-mean and two-network numbers over the runs' steps after
    ``skip_steps`` (the approach of a random start is left out)."""
    a = [r[0][skip_steps:] for r in runs]
    power = sum(float(np.sum(x * x)) for x in a)
    out: dict[str, float] = {"robot_steps": int(sum(x.shape[0] * x.shape[1] for x in a))}
    out["rms_error"] = float(np.sqrt(power / out["robot_steps"]))
    for lag in LAGS:
        num = sum(float(np.sum(x[lag:] * x[:-lag])) for x in a)
        den = sum(float(np.sum(x[:-lag] * x[:-lag])) for x in a)
        out[f"rho({lag})"] = num / den
    for w in WINDOWS:
        kernel = np.ones(w) / w
        kept = 0.0
        total = 0.0
        for x in a:
            flat = x.reshape(len(x), -1)
            ma = np.stack(
                [np.convolve(flat[:, k], kernel, mode="valid") for k in range(flat.shape[1])], 1
            )
            kept += float(np.sum(ma * ma))
            total += float(np.sum(flat[w - 1 :] ** 2))
        out[f"ma({w})"] = kept / total
    if runs[0][1] is not None:
        b = [r[1][skip_steps:] for r in runs]
        ab = sum(float(np.sum(x * y)) for x, y in zip(a, b, strict=True))
        bb = sum(float(np.sum(y * y)) for y in b)
        out["corr(A,B)"] = ab / np.sqrt(power * bb)
        mean_err = sum(float(np.sum(((x + y) / 2) ** 2)) for x, y in zip(a, b, strict=True))
        out["ens"] = mean_err / power
        out["B_over_A"] = bb / power
    out["final_error_median"] = float(np.median([r[2][-1] for r in runs]))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="triangulation", help="the network that drives")
    parser.add_argument(
        "--other", default=None, help="a second network, evaluated on the same states"
    )
    parser.add_argument("--sizes", type=int, nargs="+", default=[5, 9])
    parser.add_argument("--starts", type=int, default=3, help="starts per kind and size")
    parser.add_argument("--out", default=None, help="JSON of the printed numbers")
    args = parser.parse_args()
    policy = bulletform.load_policy(args.policy, fast=True)
    other = bulletform.load_policy(args.other, fast=True) if args.other else None
    result = {}
    for n in args.sizes:
        for kind, lattice, duration, skip in (
            ("hold", True, 30.0, 0),
            ("random", False, 60.0, 600),
        ):
            seeds = [1000 + 100 * n + s for s in range(args.starts)]
            runs = [run(policy, other, n, s, duration, lattice) for s in seeds]
            row = stats(runs, skip)
            result[f"{kind} N={n}"] = row
            print(f"{kind} N={n} (seeds {seeds[0]}-{seeds[-1]}, after step {skip}):")
            print("  " + ", ".join(f"{k} {v:.3g}" for k, v in row.items()))
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"policy": args.policy, "other": args.other, "rows": result}, fh, indent=1)


if __name__ == "__main__":
    main()
