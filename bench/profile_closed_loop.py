"""Where a closed-loop step goes: 100 steps of the shipped triangulation policy with N = 9 under
pyinstrument (``pip install pyinstrument``). ``--lidar-source FILE`` swaps in another lidar.py
(e.g. ``git show 955ce70:bulletform/sim/lidar.py > /tmp/old_lidar.py``; one that imports
modules since changed needs those too) for a before/after.

    python bench/profile_closed_loop.py [--lidar-source FILE] > bench/profile_after.txt
"""

import argparse
import importlib.util
import inspect
import sys
import time

from pyinstrument import Profiler

from bulletform.envs import FormationEnv
from bulletform.policy.checkpoint import load_policy

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--lidar-source", default=None, help="path of an older bulletform/sim/lidar.py")
ap.add_argument("--steps", type=int, default=100)
args = ap.parse_args()

env = FormationEnv(num_robots=9)
if args.lidar_source:
    spec = importlib.util.spec_from_file_location("other_lidar", args.lidar_source)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["other_lidar"] = mod
    spec.loader.exec_module(mod)
    other = mod.Lidar(mod.LidarConfig())

    takes_boxes = "boxes" in inspect.signature(other.occupancy_maps).parameters

    class _Adapter:  # versions before 955ce70 took no bounding boxes
        def occupancy_maps(self, client, pos, head, rng, ground, boxes=None):
            extra = (boxes,) if takes_boxes else ()
            return other.occupancy_maps(client, pos, head, rng, ground, *extra)

    env.lidar = _Adapter()
policy = load_policy("triangulation", fast=True)
obs, info = env.reset(seed=0)
for _ in range(10):
    obs, *_ = env.step(policy.act(obs))
prof = Profiler(interval=0.002)
prof.start()
t = time.perf_counter()
for _ in range(args.steps):
    obs, *_ = env.step(policy.act(obs))
elapsed = time.perf_counter() - t
prof.stop()
print(
    f"lidar: {args.lidar_source or 'current'}; {1e3 * elapsed / args.steps:.1f} ms per closed-loop step"
)
print(prof.output_text(unicode=False, color=False))
