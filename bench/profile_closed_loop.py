"""Where a closed-loop step goes: the shipped triangulation policy (``learned``), the expert with
the LIDAR on (``lidar``: ``env.step`` as a user stepping the env meets it) or off (``expert``)
for ``--steps`` steps at ``--num-robots``, with each stage timed (LIDAR maps, physics, policy,
Gabriel graph and expert, the rest) and the functions taking the most time of their own under
cProfile.

    python bench/profile_closed_loop.py --num-robots 20 > bench/profile_closed_loop_n20.txt
    python bench/profile_closed_loop.py --controller lidar --num-robots 5 > bench/profile_env_step_n5.txt
"""

import argparse
import cProfile
import io
import os
import pstats
import time

import torch

from bulletform.cli.bench import _time_calls
from bulletform.envs import FormationEnv
from bulletform.envs import layers as env_layers
from bulletform.machine import cpu_isa, cpu_model
from bulletform.policy.checkpoint import load_policy

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--num-robots", type=int, default=20, help="team size (default 20)")
ap.add_argument("--steps", type=int, default=100, help="profiled control steps (default 100)")
ap.add_argument("--controller", choices=["learned", "lidar", "expert"], default="learned")
ap.add_argument("--top", type=int, default=25, help="cProfile rows to print")
args = ap.parse_args()
if args.num_robots < 2 or args.steps < 1:
    ap.error("--num-robots must be >= 2 and --steps >= 1")

learned = args.controller == "learned"
env = FormationEnv(num_robots=args.num_robots, observe=args.controller != "expert", expert="paper")
policy = load_policy("triangulation", fast=True) if learned else None
obs, info = env.reset(seed=0)
for _ in range(10):  # warm up (numba, torch kernels)
    obs, _, _, _, info = env.step(policy.act(obs) if learned else info["expert_action"])

stages = {
    "LIDAR maps (Lidar.maps)": _time_calls(env.lidar, "maps"),
    "physics (World.step)": _time_calls(env.world, "step"),
    "poses (World.poses)": _time_calls(env.world, "poses"),
    "wheel commands": _time_calls(env.world, "set_wheel_speeds"),
    "expert labels": _time_calls(env, "expert"),
}
stages["Gabriel graph"] = _time_calls(env_layers, "gabriel_edges")  # what the team layer calls
if learned:
    stages["policy (Policy.act)"] = _time_calls(policy, "act")
prof = cProfile.Profile()
t = time.perf_counter()
prof.enable()
for _ in range(args.steps):
    obs, _, _, _, info = env.step(policy.act(obs) if learned else info["expert_action"])
prof.disable()
elapsed = time.perf_counter() - t
env.close()

ms = 1e3 * elapsed / args.steps
print(
    f"{args.controller} closed loop, N = {args.num_robots}, {args.steps} steps: {ms:.1f} ms per "
    f"step, {env.dt * 1e3 / ms:.2f} sim s per wall s (under cProfile, which adds its overhead)"
)
print(
    f"CPU: {cpu_model()} / {cpu_isa()}, {os.cpu_count()} cores, torch threads "
    f"{torch.get_num_threads()}"
)
print()
print("| stage | ms per step | share |")
print("|---|---|---|")
rest = elapsed
for name, spent in stages.items():
    rest -= spent[0]
    print(f"| {name} | {1e3 * spent[0] / args.steps:.2f} | {100 * spent[0] / elapsed:.0f} % |")
print(
    f"| the rest (Python, env bookkeeping) | {1e3 * rest / args.steps:.2f} | {100 * rest / elapsed:.0f} % |"
)
print()
buf = io.StringIO()
pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(args.top)
print(buf.getvalue())
