"""Where a learner step goes: forward + backward time of each CNN block (plain PyTorch, training
mode) on the trainer's mini-batch (4 teams of N = 5 from expert-driven training starts), then
the whole step plain and with the sparse first blocks, and torch.profiler's operator table of
each.

    python bench/profile_learner_step.py > bench/profile_learner_step.txt
"""

import argparse
import time

import torch
import torch.nn.functional as F
from torch.profiler import ProfilerActivity, profile

from bulletform.cli.bench_training import _batches, training_maps
from bulletform.machine import cpu_model
from bulletform.policy.model import FormationPolicy, PolicyConfig
from bulletform.policy.sparse_blocks import SparseTrainingForward

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--steps", type=int, default=20)
ap.add_argument("--threads", type=int, default=2)
args = ap.parse_args()
torch.set_num_threads(args.threads)

maps, gso, act = training_maps()
batches = _batches(maps, gso, act, args.steps + 5)
torch.manual_seed(0)
model = FormationPolicy(PolicyConfig(aggregation="mean")).train()
opt = torch.optim.RMSprop(model.parameters(), lr=1e-4)
fast = SparseTrainingForward(model)
print(f"cpu: {cpu_model()}; torch {torch.__version__}; {args.threads} threads")
print(f"batch: {tuple(batches[0][0].shape)} maps, {100 * (maps > 0).mean():.2f} % cells occupied\n")


def ms(fn, n=10):
    fn()
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return 1e3 * (time.perf_counter() - t) / n


print("plain blocks, training mode (ms):")
x = batches[0][0]
inputs = [x]
with torch.no_grad():
    for block in model.encoder.blocks:
        inputs.append(block(inputs[-1]))
for k, block in enumerate(model.encoder.blocks):
    inp = inputs[k].detach().clone().requires_grad_(k > 0)  # the maps need no gradient
    g = torch.randn_like(inputs[k + 1])
    fw = ms(lambda: block(inp))
    fb = ms(lambda: block(inp).backward(g))
    print(
        f"  block {k + 1} {str(tuple(inp.shape)):18s} forward {fw:6.1f}  forward+backward {fb:6.1f}"
    )


def step(forward, batch):
    xb, ei, t = batch
    opt.zero_grad(set_to_none=True)
    F.mse_loss(forward(xb, ei), t).backward()
    opt.step()


for name, forward in (("plain", model), ("sparse first blocks", fast)):
    for b in batches[:5]:
        step(forward, b)
    t0 = time.perf_counter()
    for b in batches[5:]:
        step(forward, b)
    per = 1e3 * (time.perf_counter() - t0) / args.steps
    print(f"\nwhole step, {name}: {per:.1f} ms ({args.steps} steps)")
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for b in batches[5:15]:
            step(forward, b)
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=12))
