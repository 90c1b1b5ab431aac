"""How often the P3-DX tips onto its nose (urdf/README.md, "Centre of mass").

    python experiments/n9-robot-check/pitch.py expert 9 400 0 1
    python experiments/n9-robot-check/pitch.py learned 9 600 1900 1901

Prints, per seed: the 1st/50th/99th percentile of the robots' pitch (degrees, nose down > 0),
the share of robot-steps pitched beyond 5 degrees, and the share with the body box (link -1)
touching the ground. The URDFs are the corrected ones since commit a9d10bd (2026-12-17); run with
``PYTHONPATH`` pointing at a checkout of 6d06552 or earlier to measure the former robot.
"""

import sys

import numpy as np
import pybullet as p

from bulletform.envs import FormationEnv
from bulletform.policy.checkpoint import load_policy


def main(controller: str, n: int, steps: int, seeds: list[int]) -> None:
    policy = load_policy("triangulation", fast=True) if controller == "learned" else None
    for seed in seeds:
        env = FormationEnv(num_robots=n, observe=policy is not None)
        try:
            obs, info = env.reset(seed=seed)
            w, pitch, touching = env.world, [], []
            for _ in range(steps):
                act = policy.act(obs) if policy else info["expert_action"]
                obs, _, _, _, info = env.step(act)
                for body in w.robots:
                    q = p.getBasePositionAndOrientation(body, physicsClientId=w.client)[1]
                    pitch.append(np.degrees(p.getEulerFromQuaternion(q)[1]))
                    contacts = p.getContactPoints(body, w.ground, -1, -1, physicsClientId=w.client)
                    touching.append(len(contacts) > 0)
        finally:
            env.close()
        pitch = np.array(pitch)
        print(
            f"seed {seed}: pitch percentiles 1/50/99 {np.percentile(pitch, [1, 50, 99]).round(1)} deg,"
            f" beyond 5 deg {np.mean(pitch > 5):.3f}, body on the ground {np.mean(touching):.3f}"
        )


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), [int(s) for s in sys.argv[4:]])
