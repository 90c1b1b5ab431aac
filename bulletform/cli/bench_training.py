"""``make bench``'s training section: learner updates per second (plain vs sparse, same batches,
side by side), how far 50 updates of each drift apart (and how far plain fp32 drifts from
float64 on the same batches), collection snapshots per second, and a DAgger round's wall time
with 0, 1 and 2 Ray workers.

``python -m bulletform.cli.bench_training`` prints the section as JSON (``make bench`` stores it
under ``training`` in ``bench/results.json``).
"""

from __future__ import annotations

import argparse
import copy
import importlib.util
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from bulletform.learning.batch import team_batch
from bulletform.learning.config import load_config
from bulletform.policy.model import FormationPolicy, PolicyConfig
from bulletform.policy.sparse_blocks import SparseTrainingForward

SMOKE = Path(__file__).resolve().parents[2] / "train" / "smoke.toml"


def training_maps(
    episodes: int = 4, every: int = 10, steps: int = 800
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Team snapshots of the training task (N = 5, expert-driven episodes of ``steps`` control
    steps, 40 s by default, one every ``every`` steps): maps ``(T, 5, 100, 100)`` uint8, GSOs,
    expert actions."""
    from bulletform.envs.factory import make_env

    maps, gso, act = [], [], []  # episodes = 1: a quick run (tests)
    env = make_env("triangulation", 5)
    try:
        for seed in range(episodes):
            obs, info = env.reset(seed=seed)
            for k in range(steps):
                if k % every == 0:
                    maps.append(obs["occupancy"].copy())
                    gso.append(obs["gso"].copy())
                    act.append(info["expert_action"].copy())
                obs, _, _, _, info = env.step(info["expert_action"])
    finally:
        env.close()
    return np.array(maps), np.array(gso), np.array(act, dtype=np.float32)


def _batches(maps, gso, act, count: int, teams: int = 4, seed: int = 0) -> list[tuple]:
    """The trainer's mini-batches: ``teams`` whole-team snapshots (B = 16 of 5 → 4 teams)."""
    rng = np.random.default_rng(seed)
    out = []
    mobile = np.ones(maps.shape[1], bool)
    for _ in range(count):
        idx = np.sort(rng.integers(0, len(maps), teams))
        b = team_batch(list(zip(maps[idx], gso[idx], act[idx], strict=True)), mobile)
        out.append((b.maps, b.edge_index, b.target))
    return out


def _first_batch_grad_gap(plain, fast, fast_model, batch) -> float:
    """The largest relative gap between the plain and the sparse forward's gradients on one
    batch before any step (the sharp comparison), per parameter relative to its largest entry."""
    grads = {}
    x, ei, t = batch
    for name, forward, model in (("plain", plain, plain), ("fast", fast, fast_model)):
        model.zero_grad(set_to_none=True)
        F.mse_loss(forward(x, ei), t).backward()
        grads[name] = {k: p.grad.clone() for k, p in model.named_parameters()}
    return max(
        ((grads["fast"][k] - g).abs().max() / g.abs().max()).item()
        for k, g in grads["plain"].items()
    )


def bench_learner(updates: int = 50, threads: int = 2, episodes: int = 4, steps: int = 800) -> dict:
    """Plain and sparse learner steps (RMSprop, lr 1e-4, the shipped recipe's mean GNN) on the
    same ``updates`` mini-batches, interleaved step by step so both see the same machine load."""
    torch.set_num_threads(threads)
    maps, gso, act = training_maps(episodes, steps=steps)
    batches = _batches(maps, gso, act, updates)
    torch.manual_seed(0)
    plain = FormationPolicy(PolicyConfig(aggregation="mean")).train()
    fast_model, exact = copy.deepcopy(plain), copy.deepcopy(plain).double()
    fast = SparseTrainingForward(fast_model)
    opts = [torch.optim.RMSprop(m.parameters(), lr=1e-4) for m in (plain, fast_model, exact)]

    def step(forward, opt, x, ei, t):
        opt.zero_grad(set_to_none=True)
        F.mse_loss(forward(x, ei), t).backward()
        opt.step()

    grad_rel = _first_batch_grad_gap(plain, fast, fast_model, batches[0])
    times: dict[str, list[float]] = {"plain": [], "fast": []}
    for x, ei, t in batches:
        for name, forward, opt in (("plain", plain, opts[0]), ("fast", fast, opts[1])):
            t0 = time.perf_counter()
            step(forward, opt, x, ei, t)
            times[name].append(time.perf_counter() - t0)
    for x, ei, t in batches:
        step(exact, opts[2], x.double(), ei, t.double())

    def gap(a, b):
        return max(
            (p.double() - q.double()).abs().max().item()
            for p, q in zip(a.parameters(), b.parameters(), strict=True)
        )

    plain_s, fast_s = (float(np.median(times[k][1:] or times[k])) for k in ("plain", "fast"))
    occupied = float(np.mean(maps > 0))
    plain_vs_fp64 = gap(plain, exact)
    return {
        "batch": "4 whole-team snapshots of N = 5 (20 maps), expert-driven training starts",
        "occupied_share": occupied,
        "threads": threads,
        "updates": updates,
        "plain_updates_per_s": 1 / plain_s,
        "fast_updates_per_s": 1 / fast_s,
        "plain_ms_per_update": 1e3 * plain_s,
        "fast_ms_per_update": 1e3 * fast_s,
        "fast_vs_plain": plain_s / fast_s,
        "max_grad_diff_rel_first_batch": grad_rel,
        "grad_tolerance_rel": 1e-3,
        f"max_weight_diff_{updates}_updates": gap(fast_model, plain),
        f"plain_fp32_vs_fp64_max_weight_diff_{updates}_updates": plain_vs_fp64,
        f"fast_vs_fp64_max_weight_diff_{updates}_updates": gap(fast_model, exact),
        f"weight_tolerance_{updates}_updates": 2 * plain_vs_fp64,
        "weight_tolerance_rule": "2 x the plain fp32 path's own gap to float64 on the same "
        "updates (RMSprop steps every entry by about +-10 lr whatever its gradient's size, so "
        "entries whose gradient is zero up to rounding move in a direction rounding sets)",
    }


def bench_collection(seconds: float = 20.0) -> dict:
    """Snapshots per second of collection (one process, LIDAR on): expert-driven (β = 1) and
    learner-driven (β = 0, an untrained fp32 learner through FastPolicy), N = 5 and 9."""
    from bulletform.learning.collect import Collector, Snapshots

    out = {}
    for n in (5, 9):
        for name, beta in (("expert", 1.0), ("learner", 0.0)):
            cfg = load_config(
                SMOKE,
                [
                    f"num_robots={n}",
                    f"max_episode_s={seconds}",
                    "early_stop_error=0",
                    f"beta_start={beta}",
                    "bf16=false",
                ],
            )
            c = Collector(cfg)
            try:
                torch.manual_seed(0)
                model = FormationPolicy()
                sink = Snapshots()
                t0 = time.perf_counter()
                c.run(1, np.random.default_rng(0), model, sink)
                out[f"{name}_snapshots_per_s_N{n}"] = len(sink) / (time.perf_counter() - t0)
            finally:
                c.close()
    return out


def bench_round(workers: tuple[int, ...] = (0, 1, 2), seconds: float = 10.0) -> dict:
    """Wall time of one 4-episode DAgger round (smoke config, 10 s episodes, N = 5, 2 updates
    each) with K = 0, 1, 2 Ray workers; the Ray start-up is timed apart."""
    from bulletform.learning.dagger import DaggerTrainer

    out = {}
    if any(workers) and importlib.util.find_spec("ray") is None:
        print(
            "[training/round: Ray is not installed, so the rows with Ray workers are skipped "
            "(make install EXTRAS=dev,pettingzoo,ray, or pip install 'bulletform[ray]')]",
            file=sys.stderr,
            flush=True,
        )
        workers = tuple(k for k in workers if k == 0)
    for k in workers:
        cfg = load_config(
            SMOKE,
            [
                "episodes=4",
                "episodes_per_round=4",
                f"max_episode_s={seconds}",
                "early_stop_error=0",
                "bf16=false",
                "threads=1",
                f"workers={k}",
            ],
        )
        with tempfile.TemporaryDirectory() as tmp:
            t = DaggerTrainer(cfg, Path(tmp) / "r")
            try:
                if k:
                    from bulletform.learning.workers import RayCollectors

                    t0 = time.perf_counter()
                    t.workers = RayCollectors(cfg, k)
                    out[f"ray_start_s_K{k}"] = time.perf_counter() - t0
                t0 = time.perf_counter()
                t.collect_round([1, 2, 3, 4])
                out[f"round_collect_s_K{k}"] = time.perf_counter() - t0
            finally:
                t.close()
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(
        prog="python -m bulletform.cli.bench_training", description=__doc__
    )
    ap.add_argument("--updates", type=int, default=50, help="learner updates timed per path")
    ap.add_argument(
        "--quick",
        action="store_true",
        help="a smoke run (tests): one 10 s episode of maps, 1 s episodes, no Ray rounds",
    )
    args = ap.parse_args(argv)
    res = {}
    q = args.quick
    for name, fn in (
        (
            "learner",
            lambda: (
                bench_learner(args.updates, episodes=1, steps=200)
                if q
                else bench_learner(args.updates)
            ),
        ),
        ("collection", lambda: bench_collection(1.0 if q else 20.0)),
        ("round", lambda: bench_round((0,) if q else (0, 1, 2), 1.0 if q else 10.0)),
    ):
        t = time.time()
        res.update(fn())
        print(f"[training/{name} done in {time.time() - t:.0f} s]", flush=True)
    print(json.dumps(res))
    return res


if __name__ == "__main__":
    main()
