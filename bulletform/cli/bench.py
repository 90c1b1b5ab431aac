"""``python -m bulletform bench``: performance figures measured side by side in one run (not tests).

Writes ``bench/results.json`` and prints a table: LIDAR maps/s vs the bare full-scan
``rayTestBatch`` cost, Gabriel-graph time vs N (with brute force where feasible), policy
inference per robot-step (eager vs fast), closed-loop simulated seconds per wall second, and
the resident memory of a process whose DAgger data set grows to the paper config's largest.
Each timing is the median of several repetitions.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from bulletform.constants import DT_S
from bulletform.machine import cpu_isa, cpu_model
from bulletform.sim.world import physics_signature


def _median_time(fn, reps: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def _time_calls(obj, name: str) -> list[float]:
    """Wrap ``obj.name`` (instance only) so it adds its wall time, seconds, to the returned cell."""
    fn, spent = getattr(obj, name), [0.0]

    def timed(*args, **kwargs):
        t = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[0] += time.perf_counter() - t

    setattr(obj, name, timed)
    return spent


def _interleaved_medians(runs: dict, reps: int) -> dict[str, float]:
    """Median seconds of each callable in ``runs`` after one warm-up call each, over ``reps``
    interleaved rounds, so that all see the same machine load."""
    times: dict[str, list[float]] = {k: [] for k in runs}
    for fn in runs.values():
        fn()
    for _ in range(reps):
        for name, fn in runs.items():
            t = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t)
    return {k: float(np.median(v)) for k, v in times.items()}


def _culled_rays(env, pos, head, rng) -> dict:
    """The LIDAR's culling stages in a scene: the link-box segments (``seg``), one box per robot
    (``one_box``), the height-trimmed rays cast without skipping (``cast``, noise on), and the
    endpoints ``a``, ``b`` of exactly the rays whose return is kept."""
    lidar, client = env.lidar, env.world.client
    boxes = env.world.body_boxes()
    *seg, entry, links = lidar.segments_with_entry(pos, head, boxes)
    one_box = lidar.segments(pos, head, replace(boxes, part_lo=None, part_hi=None))
    noise = rng.standard_normal((len(pos), lidar.rays_per_scan)) * lidar.config.noise_std_m
    owner, cast, s0, s1 = lidar.trim_to_kept(*seg, entry, links, noise[seg[0], seg[1]])
    a, b = lidar.endpoints(pos, head, owner, cast, s0, s1)
    ids, frac = lidar._cast(client, a, b)
    z = a[:, 2] + frac * (b[:, 2] - a[:, 2]) + lidar._dir_body[cast, 2] * noise[owner, cast]
    returns = (ids >= 0) & (ids != env.world.ground) & (z >= lidar.config.ground_filter_m)
    return {"seg": seg, "one_box": one_box, "cast": cast, "a": a[returns], "b": b[returns]}


def _bare_full_scan(lidar, pos, head, client):
    """A callable casting the full scan's rays of every robot (culling off, ``rayTestBatch``
    only, nothing made of the returns), and how many rays that is."""
    import pybullet as p

    from bulletform.sim.lidar import MAX_RAYS_PER_BATCH

    full = lidar.__class__(lidar.config.__class__(culling=False))
    a, b = full.endpoints(pos, head, *full.segments(pos, head))

    def bare():
        for k in range(0, len(a), MAX_RAYS_PER_BATCH):
            p.rayTestBatch(
                a[k : k + MAX_RAYS_PER_BATCH],
                b[k : k + MAX_RAYS_PER_BATCH],
                numThreads=full.config.num_threads,
                physicsClientId=client,
            )

    return bare, int(len(a))


def bench_lidar(reps: int) -> dict:
    """LIDAR maps/s in a converged 9-robot scene against the bare full-scan ``rayTestBatch``;
    ``make bench`` runs ``3 * --reps`` interleaved repetitions (they are short, the machine noisy)."""
    from bulletform.envs import FormationEnv

    env = FormationEnv(num_robots=9, expert="paper")
    try:
        _, info = env.reset(seed=0)
        for _ in range(200):  # a converged 9-robot formation: neighbours 2 m apart
            _, _, _, _, info = env.step(info["expert_action"])
        pos, head = env.world.poses()
        lidar, client = env.lidar, env.world.client
        rng = np.random.default_rng(0)
        rays = _culled_rays(env, pos, head, rng)
        bare, full_rays = _bare_full_scan(lidar, pos, head, client)
        no_skip = lidar.__class__(replace(lidar.config, skip_redundant=False))
        lidar = lidar.__class__(replace(lidar.config, skip_redundant=True))  # the default

        def maps_with(lid):
            return lambda: lid.occupancy_maps(
                client, pos, head, rng, env.world.ground, env.world.body_boxes()
            )

        t = _interleaved_medians(
            {
                "skip": maps_with(lidar),
                "no_skip": maps_with(no_skip),
                "hits_only": lambda: lidar._cast(client, rays["a"], rays["b"]),
                "bare": bare,
            },
            reps,
        )
        marked = int(maps_with(lidar)().sum())  # one more skipping build, for its counts
        counts = dict(lidar.last_counts)
        return {
            "scene": "N = 9 converged triangulation, default VLP-16 (16 x 900 rays)",
            "maps_per_s": 9 / t["skip"],
            "full_scan_maps_per_s": 9 / t["bare"],
            "speedup_vs_full_scan": t["bare"] / t["skip"],
            "speedup_without_redundant_skip": t["bare"] / t["no_skip"],
            "rays_cast_per_step": counts["pass1"] + counts["pass2"],
            "rays_cast_pass1": counts["pass1"],
            "rays_cast_pass2": counts["pass2"],
            "map_cells_marked": marked,
            "rays_cast_without_redundant_skip": int(len(rays["cast"])),
            "rays_cast_before_height_trim": int(len(rays["seg"][1])),
            "rays_cast_one_box_per_robot": int(len(rays["one_box"][1])),
            "rays_returning_a_robot": int(len(rays["a"])),
            "returning_rays_only_ms": 1e3 * t["hits_only"],
            "speedup_casting_returning_rays_only": t["bare"] / t["hits_only"],
            "rays_full_scan": full_rays,
            "full_scan_rays_per_s": full_rays / t["bare"],
        }
    finally:
        env.close()


def bench_env_step(steps: int) -> dict:
    """Median wall time of ``env.step`` (LIDAR on, expert actions), the share spent in ray
    casting, and the same step with ``rayTestBatch`` on one thread (``num_threads=1``; the
    default 0 uses every core), the two envs stepped in turn."""
    from bulletform.envs import FormationEnv

    out = {}
    for n in (5, 9):
        env = FormationEnv(num_robots=n, expert="paper")
        one = FormationEnv(num_robots=n, expert="paper", lidar={"num_threads": 1})
        try:
            _, info = env.reset(seed=0)
            _, info_one = one.reset(seed=0)
            cast = _time_calls(env.lidar, "_cast")
            ts, ts_one = [], []
            for _ in range(steps):
                t = time.perf_counter()
                _, _, _, _, info = env.step(info["expert_action"])
                ts.append(time.perf_counter() - t)
                t = time.perf_counter()
                _, _, _, _, info_one = one.step(info_one["expert_action"])
                ts_one.append(time.perf_counter() - t)
            out[str(n)] = {
                "median_step_ms": 1e3 * float(np.median(ts)),
                "ray_cast_share": float(cast[0] / np.sum(ts)),
                "median_step_ms_one_ray_thread": 1e3 * float(np.median(ts_one)),
            }
        finally:
            env.close()
            one.close()
    return out


def bench_vector_env(steps: int, sizes=(1, 4, 16), n: int = 5) -> dict:
    """Team steps per second of K worlds at N = ``n`` (LIDAR on, expert actions) through
    Gymnasium's sync and async vector envs and the native one (``vector_entry_point``), each
    timed over ``steps`` vector steps after two; the modes of one K run in turn."""
    import gymnasium as gym

    import bulletform  # noqa: F401  (registers the envs)

    out = {}
    for k in sizes:
        row = {}
        for mode in ("sync", "async", "vector_entry_point"):
            vec = gym.make_vec(
                "bulletform/Formation-v0",
                num_envs=k,
                vectorization_mode=mode,
                num_robots=n,
                expert="paper",
            )
            try:
                _, info = vec.reset(seed=0)
                for _ in range(2):
                    info = vec.step(info["expert_action"])[4]
                t = time.perf_counter()
                for _ in range(steps):
                    info = vec.step(info["expert_action"])[4]
                row["native" if mode == "vector_entry_point" else mode] = (
                    k * steps / (time.perf_counter() - t)
                )
            finally:
                vec.close()
        row["native_over_sync"] = row["native"] / row["sync"]
        out[str(k)] = row
    return out


def bench_recording(steps: int, sizes=(5, 20)) -> dict:
    """The cost of :class:`~bulletform.wrappers.RecordRosbag` (``every=1``): median ms per step
    of the same episode (expert actions) recorded, not recorded (``observe="both"``, as the
    recorder needs) and with maps only (``observe=True``), the three stepped in turn, and the
    bag's size per simulated minute. ``skipped`` without the ros extra."""
    try:
        import rosbags  # noqa: F401
    except ImportError:
        print("recording: skipped, rosbags is not installed (pip install 'bulletform[ros]')")
        return {"skipped": "rosbags not installed"}
    import tempfile

    from bulletform.envs import FormationEnv
    from bulletform.wrappers import RecordRosbag

    out = {}
    for n in sizes:
        with tempfile.TemporaryDirectory() as tmp:
            envs: dict[str, Any] = {
                "maps_only": FormationEnv(num_robots=n, expert="paper"),
                "plain": FormationEnv(num_robots=n, expert="paper", observe="both"),
                "recorded": RecordRosbag(
                    FormationEnv(num_robots=n, expert="paper", observe="both"), Path(tmp) / "b"
                ),
            }
            try:
                infos = {k: env.reset(seed=0)[1] for k, env in envs.items()}
                times: dict[str, list[float]] = {k: [] for k in envs}
                for _ in range(steps):
                    for k, env in envs.items():
                        t = time.perf_counter()
                        infos[k] = env.step(infos[k]["expert_action"])[4]
                        times[k].append(time.perf_counter() - t)
            finally:
                for env in envs.values():
                    env.close()
            bag = envs["recorded"].bags[0]
            size = sum(f.stat().st_size for f in bag.iterdir())
            ms = {k: 1e3 * float(np.median(v)) for k, v in times.items()}
            out[str(n)] = {
                "maps_only_step_ms": ms["maps_only"],
                "plain_step_ms": ms["plain"],
                "recorded_step_ms": ms["recorded"],
                "recording_ms": ms["recorded"] - ms["plain"],
                "recording_share": (ms["recorded"] - ms["plain"]) / ms["plain"],
                "bag_mb_per_sim_minute": size / 1e6 / ((steps + 1) * DT_S) * 60,
            }
    return out


def bench_gabriel(reps: int) -> dict:
    from bulletform.graph import (
        DENSE_MAX_N,
        gabriel_edges,
        gabriel_edges_bruteforce,
        gabriel_edges_delaunay,
    )

    rng = np.random.default_rng(0)
    table = {}
    for n in (10, 30, 100, 300, 1000):
        pts = rng.uniform(-np.sqrt(n) * 2, np.sqrt(n) * 2, (n, 2))
        row = {"delaunay_ms": 1e3 * _median_time(lambda: gabriel_edges_delaunay(pts), reps)}
        if n <= DENSE_MAX_N:  # what gabriel_edges runs for teams this small
            row["dense_ms"] = 1e3 * _median_time(lambda: gabriel_edges(pts), reps)
        if n <= 100:
            row["bruteforce_ms"] = 1e3 * _median_time(lambda: gabriel_edges_bruteforce(pts), 1, 0)
        table[str(n)] = row
    return {"n1000_ms": table["1000"]["delaunay_ms"], "ms_vs_n": table}


def bench_policy(reps: int) -> dict:
    import torch

    from bulletform.policy import FormationPolicy
    from bulletform.policy.fast import FastPolicy

    torch.manual_seed(0)
    model = FormationPolicy().eval()
    fast, fast16 = FastPolicy(model), FastPolicy(model, bf16=True)
    rng = np.random.default_rng(0)
    out: dict[str, Any] = {
        "maps": "LIDAR maps and Gabriel graph of a team after 20 expert steps from seed 0",
        "ms_per_robot_step": {},
        "fast_ms_per_robot_step": {},
        "bf16_ms_per_robot_step": {},
        "random_maps": "uniform 2 % occupied cells (scattered, unlike LIDAR returns)",
        "random_maps_fast_ms_per_robot_step": {},
    }
    for n in (5, 9, 20):
        scattered = (rng.random((n, 100, 100)) < 0.02).astype(np.uint8)
        complete = np.ones((n, n), np.float32) - np.eye(n, dtype=np.float32)
        out["random_maps_fast_ms_per_robot_step"][str(n)] = (
            1e3 * _median_time(lambda: fast.act(scattered, complete), reps) / n
        )
        occ, gso = _team_observation(n)
        out["ms_per_robot_step"][str(n)] = (
            1e3 * _median_time(lambda: model.act_batched(occ, gso), reps) / n
        )
        out["fast_ms_per_robot_step"][str(n)] = (
            1e3 * _median_time(lambda: fast.act(occ, gso), reps) / n
        )
        out["bf16_ms_per_robot_step"][str(n)] = (
            1e3 * _median_time(lambda: fast16.act(occ, gso), reps) / n
        )
        if n == 9:
            ref = model.act_batched(occ, gso)
            out["fast_max_abs_error"] = float(np.abs(fast.act(occ, gso) - ref).max())
            out["bf16_max_abs_error"] = float(np.abs(fast16.act(occ, gso) - ref).max())
    out["fast_vs_eager"] = out["ms_per_robot_step"]["9"] / out["fast_ms_per_robot_step"]["9"]
    out["bf16_vs_eager"] = out["ms_per_robot_step"]["9"] / out["bf16_ms_per_robot_step"]["9"]
    out["threads"] = torch.get_num_threads()
    return out


def _team_observation(n: int, steps: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """``occupancy, gso`` of an ``n``-robot team after ``steps`` expert steps from seed 0."""
    from bulletform.envs import FormationEnv

    env = FormationEnv(num_robots=n, expert="paper")
    try:
        obs, info = env.reset(seed=0)
        for _ in range(steps):
            obs, _, _, _, info = env.step(info["expert_action"])
        return obs["occupancy"], obs["gso"]
    finally:
        env.close()


def bench_closed_loop(steps: int, repeats: int, sizes=(5, 9, 20, 50)) -> dict:
    """Simulated seconds per wall second over ``steps`` control steps from the same start, the
    median of ``repeats`` runs per N (``sizes``) and controller (each in a fresh environment)."""
    from bulletform.envs import FormationEnv
    from bulletform.policy.checkpoint import load_policy
    from bulletform.policy.model import FormationPolicy
    from bulletform.policy.runtime import Policy

    try:
        policy = load_policy("triangulation", fast=True)
        which = "shipped triangulation (fast fp32)"
    except FileNotFoundError:
        policy, which = Policy(FormationPolicy(), fast=True), "untrained (no shipped weights)"
    out: dict[str, Any] = {
        "policy": which,
        "repeats": repeats,
        "sim_s_per_wall_s": {},
        "expert_sim_s_per_wall_s": {},
        # the expert runs' time in World.step (pybullet stepSimulation, 6 substeps at 120 Hz) per
        # control step, and dt / that: the rate the loop would reach if nothing else took time
        "expert_physics_ms_per_step": {},
        "expert_physics_bound_sim_s_per_wall_s": {},
        "runs": {},  # every run's rate, "<key>/<N>" -> list (the machine's noise, in the open)
    }
    for n in sizes:
        for key, observe in (("sim_s_per_wall_s", True), ("expert_sim_s_per_wall_s", False)):
            rates, physics = [], []
            for _ in range(repeats):
                env = FormationEnv(num_robots=n, observe=observe, expert="paper")
                try:
                    obs, info = env.reset(seed=0)
                    spent = _time_calls(env.world, "step")
                    t = time.perf_counter()
                    for _ in range(steps):
                        act = policy.act(obs) if observe else info["expert_action"]
                        obs, _, _, _, info = env.step(act)
                    rates.append(steps * env.dt / (time.perf_counter() - t))
                    physics.append(spent[0] / steps)
                finally:
                    env.close()
            out[key][str(n)] = float(np.median(rates))
            out["runs"][f"{key}/{n}"] = [float(r) for r in rates]
            if not observe:
                ms = float(np.median(physics)) * 1e3
                out["expert_physics_ms_per_step"][str(n)] = ms
                out["expert_physics_bound_sim_s_per_wall_s"][str(n)] = 1e3 * env.dt / ms
                out["runs"][f"expert_physics_ms_per_step/{n}"] = [1e3 * s for s in physics]
    return out


def bench_dataset(records: int, batches: int) -> dict:
    """Memory while a data set grows to ``records`` snapshots, measured in a fresh process
    (``bulletform.cli.dataset_memory``) so nothing else this benchmark loaded counts."""
    cmd = [sys.executable, "-m", "bulletform.cli.dataset_memory"]
    cmd += ["--records", str(records), "--batches", str(batches)]
    # its notes (a skipped Ray row) go to stderr, which is passed through
    out = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def bench_training(updates: int = 50, quick: bool = False) -> dict:
    """Learner updates per second (plain vs fast), their drift, collection rates and a DAgger
    round with 0-2 Ray workers, in a fresh process (``bulletform.cli.bench_training``)."""
    cmd = [sys.executable, "-m", "bulletform.cli.bench_training", "--updates", str(updates)]
    cmd += ["--quick"] if quick else []
    # its notes (a skipped Ray row) go to stderr, which is passed through
    out = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


SECTIONS = (
    "lidar",
    "env_step",
    "vector_env",
    "recording",
    "gabriel",
    "policy",
    "closed_loop",
    "dataset",
    "training",
)


def _span(closed_loop: dict, key: str, n: str) -> str:
    """``lo–hi`` of a closed-loop figure's runs."""
    runs = closed_loop["runs"][f"{key}/{n}"]
    return f"{min(runs):.2f}–{max(runs):.2f}"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m bulletform bench", description=__doc__)
    ap.add_argument(
        "--out",
        default=None,
        help="results file (default bench/results.json; with --quick runs/bench-quick.json)",
    )
    ap.add_argument(
        "--quick",
        action="store_true",
        help="a smoke run of every section in about two minutes (1 repetition, 20 closed-loop "
        "steps at N = 5, a small data set, the training section's --quick): checks that the "
        "bench runs on this install; its numbers are not the report's",
    )
    ap.add_argument("--reps", type=int, default=7, help="repetitions per timing (median reported)")
    ap.add_argument("--steps", type=int, default=200, help="closed-loop steps per N")
    ap.add_argument(
        "--loop-repeats", type=int, default=3, help="closed-loop runs per N and controller (median)"
    )
    ap.add_argument(
        "--loop-sizes",
        type=int,
        nargs="+",
        default=[5, 9, 20, 50],
        help="team sizes of the closed-loop section (default 5 9 20 50)",
    )
    ap.add_argument(
        "--vector-sizes",
        type=int,
        nargs="+",
        default=[1, 4, 16],
        help="worlds K of the vector-env section (N = 5; default 1 4 16)",
    )
    ap.add_argument(
        "--vector-steps", type=int, default=30, help="vector steps timed per K and mode"
    )
    ap.add_argument(
        "--dataset-records",
        type=int,
        default=800_000,
        help="snapshots the memory benchmark's data set grows to (default: the most "
        "train/paper.toml can collect, 200 episodes x 200 s / 0.05 s; about 4.8 GB in a temporary folder)",
    )
    ap.add_argument(
        "--dataset-batches", type=int, default=20_000, help="mini-batches read per growth stage"
    )
    ap.add_argument(
        "--training-updates",
        type=int,
        default=50,
        help="learner updates timed per path (and compared) in the training section",
    )
    ap.add_argument(
        "--training-quick",
        action="store_true",
        help="a smoke version of the training section (short episodes, no Ray rounds)",
    )
    ap.add_argument(
        "--only",
        nargs="+",
        choices=SECTIONS,
        help="run only these sections and replace them in an existing --out file, each marked "
        "with the machine it ran on (measured_on); the other sections are kept as they are",
    )
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.quick:
        args.reps, args.steps, args.loop_repeats, args.loop_sizes = 1, 20, 1, [5]
        args.dataset_records, args.dataset_batches = 4_000, 20
        args.vector_sizes, args.vector_steps = [1, 4], 5
        args.training_updates, args.training_quick = 2, True
    if args.out is None:
        args.out = "runs/bench-quick.json" if args.quick else "bench/results.json"
    import pybullet
    import torch

    machine = {
        "cpu": cpu_model(),
        "cpu_isa": cpu_isa(),
        "cores": os.cpu_count(),
        "torch": torch.__version__,
        "pybullet": pybullet.getAPIVersion(),
        "python": platform.python_version(),
        "physics": physics_signature(),
    }
    out = Path(args.out)
    if args.only and out.is_file():
        res = json.loads(out.read_text())
    else:
        res = {"machine": machine}
    sections = {
        "lidar": lambda: bench_lidar(3 * args.reps),
        "env_step": lambda: bench_env_step(args.steps),
        "vector_env": lambda: bench_vector_env(args.vector_steps, args.vector_sizes),
        "recording": lambda: bench_recording(args.steps, (5,) if args.quick else (5, 20)),
        "gabriel": lambda: bench_gabriel(args.reps),
        "policy": lambda: bench_policy(args.reps),
        "closed_loop": lambda: bench_closed_loop(args.steps, args.loop_repeats, args.loop_sizes),
        "dataset": lambda: bench_dataset(args.dataset_records, args.dataset_batches),
        "training": lambda: bench_training(args.training_updates, args.training_quick),
    }
    for name in args.only or SECTIONS:
        t = time.time()
        res[name] = sections[name]()
        if args.only:
            res[name]["measured_on"] = machine
        print(f"[{name} done in {time.time() - t:.0f} s]", flush=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    rows = []
    if all(k in res for k in SECTIONS[:-1]):
        rows += _rows(res)
    if "training" in res:
        rows += _training_rows(res["training"])
    # a section run alone into a new file has no table rows
    w = max((len(r[0]) for r in rows), default=0)
    for a, b, c in rows:
        print(f"{a:<{w}}  {b:>16}  {c}")
    print(f"\nwrote {args.out}")
    return 0


def _training_rows(T: dict) -> list[tuple[str, str, str]]:
    k = T["updates"]
    rows = [
        (
            "learner updates/s (fast/plain)",
            f"{T['fast_vs_plain']:.2f}x",
            f"fast {T['fast_updates_per_s']:.1f}/s, plain {T['plain_updates_per_s']:.1f}/s "
            f"({T['fast_ms_per_update']:.0f} / {T['plain_ms_per_update']:.0f} ms)",
        ),
        (
            f"  max |ΔW| after {k} updates",
            f"{T[f'max_weight_diff_{k}_updates']:.1e}",
            f"tolerance {T[f'weight_tolerance_{k}_updates']:.1e} (plain fp32 vs float64 "
            f"{T[f'plain_fp32_vs_fp64_max_weight_diff_{k}_updates']:.1e}); first-batch gradients "
            f"{T['max_grad_diff_rel_first_batch']:.1e} of their largest (tolerance 1e-3)",
        ),
        *[
            (
                f"collection snapshots/s N={n}",
                f"{T[f'expert_snapshots_per_s_N{n}']:.0f}",
                f"expert-driven; learner-driven {T[f'learner_snapshots_per_s_N{n}']:.0f}",
            )
            for n in (5, 9)
        ],
    ]
    for k in (0, 1, 2):
        if f"round_collect_s_K{k}" in T:
            start = f"; Ray start-up {T[f'ray_start_s_K{k}']:.1f} s" if k else ""
            rows.append(
                (
                    f"4-episode round K={k}",
                    f"{T[f'round_collect_s_K{k}']:.1f} s",
                    f"collection wall time{start}",
                )
            )
    return rows


def _rows(res: dict) -> list[tuple[str, str, str]]:
    """The summary table: (quantity, value, detail) rows of every section."""
    return [
        *_lidar_rows(res["lidar"]),
        *_env_step_rows(res["env_step"]),
        *_vector_env_rows(res["vector_env"]),
        *_recording_rows(res["recording"]),
        *_gabriel_rows(res["gabriel"]),
        *_policy_rows(res["policy"]),
        *_closed_loop_rows(res["closed_loop"]),
        *_dataset_rows(res["dataset"]),
    ]


def _lidar_rows(L: dict) -> list[tuple[str, str, str]]:
    """The LIDAR section: maps per second and what each culling stage saves."""
    return [
        (
            "LIDAR maps/s (N=9)",
            f"{L['maps_per_s']:.1f}",
            f"full scan {L['full_scan_maps_per_s']:.1f} maps/s",
        ),
        (
            "LIDAR speedup vs full scan",
            f"{L['speedup_vs_full_scan']:.1f}x",
            f"{L['rays_cast_per_step']} of {L['rays_full_scan']} rays",
        ),
        (
            "  without redundant-ray skip",
            f"{L['speedup_without_redundant_skip']:.1f}x",
            f"{L['rays_cast_without_redundant_skip']} rays; {L['map_cells_marked']} cells marked",
        ),
        (
            "  casting only returning rays",
            f"{L['speedup_casting_returning_rays_only']:.1f}x",
            f"the {L['rays_returning_a_robot']} rays whose robot return is kept",
        ),
    ]


def _env_step_rows(steps: dict) -> list[tuple[str, str, str]]:
    """Milliseconds per env step per team size."""
    return [
        (
            f"env.step N={n} (LIDAR on)",
            f"{r['median_step_ms']:.1f} ms",
            f"{100 * r['ray_cast_share']:.0f} % in rayTestBatch; "
            f"{r['median_step_ms_one_ray_thread']:.1f} ms with rayTestBatch on one thread",
        )
        for n, r in steps.items()
        if n.isdigit()
    ]


def _vector_env_rows(V: dict) -> list[tuple[str, str, str]]:
    """Team steps per second of K worlds at N = 5 per vector mode."""
    return [
        (
            f"vector env K={k} N=5 (native)",
            f"{r['native']:.0f} team steps/s",
            f"sync {r['sync']:.0f}, async {r['async']:.0f}; native / sync {r['native_over_sync']:.2f}",
        )
        for k, r in V.items()
        if k.isdigit()
    ]


def _recording_rows(R: dict) -> list[tuple[str, str, str]]:
    """What recording a rosbag adds to a step, per team size."""
    if "skipped" in R:
        return [("RecordRosbag", "skipped", R["skipped"])]
    return [
        (
            f"RecordRosbag N={n} (every=1)",
            f"+{r['recording_ms']:.1f} ms",
            f"{100 * r['recording_share']:.0f} % of a {r['plain_step_ms']:.1f} ms step; "
            f"{r['bag_mb_per_sim_minute']:.0f} MB per simulated minute "
            f"(maps only: {r['maps_only_step_ms']:.1f} ms a step)",
        )
        for n, r in R.items()
        if n.isdigit()
    ]


def _gabriel_rows(G: dict) -> list[tuple[str, str, str]]:
    """Gabriel graph times per team size and method."""
    return [
        ("Gabriel graph N=1000", f"{G['n1000_ms']:.1f} ms", ""),
        *[
            (
                f"Gabriel N={n}",
                f"{r['delaunay_ms']:.2f} ms",
                ", ".join(
                    ([f"dense {r['dense_ms']:.2f} ms (default)"] if "dense_ms" in r else [])
                    + ([f"brute force {r['bruteforce_ms']:.1f} ms"] if "bruteforce_ms" in r else [])
                ),
            )
            for n, r in G["ms_vs_n"].items()
        ],
    ]


def _policy_rows(P: dict) -> list[tuple[str, str, str]]:
    """Policy milliseconds per robot step: eager, fast, bf16."""
    return [
        *[
            (
                f"policy ms/robot-step N={n}",
                f"eager {P['ms_per_robot_step'][n]:.2f}",
                f"fast {P['fast_ms_per_robot_step'][n]:.2f}, bf16 {P['bf16_ms_per_robot_step'][n]:.2f}"
                f"; fast on random maps {P['random_maps_fast_ms_per_robot_step'][n]:.2f}",
            )
            for n in ("5", "9", "20")
        ],
        (
            "policy fast/eager (N=9)",
            f"{P['fast_vs_eager']:.2f}x",
            f"max |Δa| {P['fast_max_abs_error']:.1e}; bf16 {P['bf16_vs_eager']:.2f}x, |Δa| {P['bf16_max_abs_error']:.1e}",
        ),
    ]


def _closed_loop_rows(C: dict) -> list[tuple[str, str, str]]:
    """Closed-loop sim seconds per wall second, learned and expert."""
    return [
        *[
            (
                f"closed loop N={n} sim s / wall s",
                f"learned {C['sim_s_per_wall_s'][n]:.2f}",
                f"expert {C['expert_sim_s_per_wall_s'][n]:.2f}; runs {_span(C, 'sim_s_per_wall_s', n)}"
                f" and {_span(C, 'expert_sim_s_per_wall_s', n)}",
            )
            for n in C["sim_s_per_wall_s"]
        ],
        *[
            (
                f"  expert physics N={n}",
                f"{C['expert_physics_ms_per_step'][n]:.2f} ms",
                f"per control step in stepSimulation; bound "
                f"{C['expert_physics_bound_sim_s_per_wall_s'][n]:.2f} sim s / wall s",
            )
            for n in C["expert_physics_ms_per_step"]
        ],
    ]


def _dataset_rows(D: dict) -> list[tuple[str, str, str]]:
    """Data-set memory by stage."""
    return [
        *[
            (
                f"data set {r['records']:,} snapshots",
                f"peak RSS {r['peak_rss_mb']:.0f} MB",
                f"anon {r['anon_mb']:.0f} MB, file-backed {r['file_mb']:.0f} MB"
                + (f"; {r['disk_mb']:.0f} MB on disk" if "disk_mb" in r else ""),
            )
            for r in D["stages"]
        ],
        (
            "  same reads by np.memmap",
            f"+{D['memmap_same_reads_file_mb']:.0f} MB",
            "file-backed resident memory they leave",
        ),
    ]


if __name__ == "__main__":
    raise SystemExit(main())
