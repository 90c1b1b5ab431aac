"""The jam traces of experiments/line-heading-240/report/README.md (2026-12-18).

    python experiments/line-heading-240/trace_jam.py POLICY SEED [HANDOVER_S]

Runs one 60 s line start (the env keywords the policy records, the fused fp32 path that
`evaluate` runs) and prints, every 5 s, E_g/d* and the mobile robots' positions; at t = 5, 10, 30
and 50 s each robot's heading, the learner's wheel speeds and the expert's for the same state.
With HANDOVER_S the expert drives from that time on (does it clear the learner's jam?).
"""

import sys

import numpy as np
import torch

from bulletform.evaluation.rollout import make_env
from bulletform.policy.checkpoint import load_policy

torch.set_num_threads(1)
policy = load_policy(sys.argv[1], fast=True)
seed = int(sys.argv[2])
handover = float(sys.argv[3]) if len(sys.argv) > 3 else float("inf")
env = make_env("line", None, observe=True, **policy.env_kwargs)
obs, info = env.reset(seed=seed)
mask = info["landmark_mask"]
steps = int(round(60.0 / env.dt))
for k in range(steps + 1):
    t, p, h = info["time"], info["positions"], info["headings"]
    act = policy.act(obs) if t < handover else info["expert_action"]
    if k % 100 == 0:
        print(
            f"t={t:5.1f} E_g/d*={info['formation_error'] * 100:6.1f} %",
            " ".join(f"({x:5.2f},{y:5.2f})" for x, y in p[~mask]),
        )
    if k in (100, 200, 600, 1000) and t < handover:
        e = info["expert_action"]  # the env's expert in this state (its own gain schedule)
        for i in np.flatnonzero(~mask):
            print(
                f"    robot {i}: heading {np.degrees(h[i]):7.1f} deg, learner {np.round(act[i], 3)},"
                f" expert {np.round(e[i], 3)}"
            )
    if k == steps:
        break
    obs, _, _, _, info = env.step(act)
