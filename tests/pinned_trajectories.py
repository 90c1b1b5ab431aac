"""Pinned closed-loop trajectories: one 100-step run (5 s) per task and one with every impairment
on, each driven by its shipped network with the LIDAR on. ``test_pinned.py`` reruns them against
``tests/data/pinned_trajectories.json``, so that a change which moves trials (physics, LIDAR,
maps, policy numerics, the impairment layers) is seen the moment it lands. Learned trials differ
between CPU kinds (oneDNN picks its kernels by instruction set), so the file records the CPU it was
made on and the test runs only there.

    python tests/pinned_trajectories.py     # re-pin (say why in the commit message)
"""

from __future__ import annotations

import hashlib
import json
import subprocess
from pathlib import Path

import numpy as np
import torch

import bulletform
from bulletform.machine import cpu_isa, cpu_model

PINNED = Path(__file__).parent / "data" / "pinned_trajectories.json"
STEPS = 100
EVERY = 10  # steps between recorded poses

# every impairment layer at once: sensing (noise, dropout, a dead ring, false returns, map
# latency), actuation (bias, noise, a stop), the team (a removal, a join) and the message channel
ALL_IMPAIRMENTS = {
    "lidar_noise_std_m": 0.1,
    "ray_dropout": 0.2,
    "dead_rings": [3],
    "spurious_rate": 0.001,
    "map_latency_steps": 2,
    "wheel_bias_std_mps": 0.02,
    "wheel_noise_std_mps": 0.02,
    "packet_loss": 0.2,
    "message_latency_steps": 2,
    "stops": [{"robot": 1, "at_s": 1.5}],
    "removals": [{"robot": 2, "at_s": 2.5}],
    "joins": [{"robot": 5, "at_s": 3.5}],
}
CASES = {  # name -> (shipped network, env keywords beyond its own, reset seed)
    "triangulation": ("triangulation-paper", {"num_robots": 5}, 11),
    "triangulation-default": ("triangulation", {"num_robots": 7}, 15),
    "line": ("line", {}, 12),
    "circle": ("circle", {}, 13),
    "triangulation-impaired": (
        "triangulation-paper",
        {"num_robots": 6, "impairments": ALL_IMPAIRMENTS},
        14,
    ),
}


def file_sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def cpu_kind() -> str:
    return f"{cpu_model()} / {cpu_isa()}"


def run(case: str) -> dict:
    """The case's trajectory: poses every ``EVERY`` steps, each step's map cell count and action
    sum, the final E_g/d*, and the network file's SHA-256."""
    network, kwargs, seed = CASES[case]
    torch.set_num_threads(1)
    policy = bulletform.load_policy(network)
    policy.reset()
    env = policy.make_env(**kwargs)  # the env the network was trained with
    obs, info = env.reset(seed=seed)
    poses, cells, actions = [], [], []
    for k in range(STEPS + 1):
        if k % EVERY == 0:
            poses.append(
                {
                    "step": k,
                    "positions": info["positions"].tolist(),
                    "headings": info["headings"].tolist(),
                }
            )
        if k == STEPS:
            break
        cells.append(int(np.asarray(obs["occupancy"]).sum()))
        action = policy.act(obs)
        actions.append(float(np.asarray(action, dtype=np.float64).sum()))
        obs, _, _, _, info = env.step(action)
    env.close()
    return {
        "network": network,
        "network_sha256": file_sha256(bulletform.policy.checkpoint.resolve(network)),
        "poses": poses,
        "map_cells": cells,
        "action_sums": actions,
        "final_error": float(info["formation_error"]),
    }


def main() -> None:
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    out = {"cpu": cpu_kind(), "commit": commit, "cases": {c: run(c) for c in CASES}}
    PINNED.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {PINNED} ({out['cpu']}, commit {commit})")


if __name__ == "__main__":
    main()
