"""Issue 57: BenchMARL's IPPO on the triangulation (5 robots, LIDAR maps, each robot its own
reward), a short run to prove the plumbing and give a number, against the DAgger network on the
same starts.

Trains for --frames frames (learning curve: each iteration's mean E_g/d* over the frames it
collected, ``curve.csv`` and ``curve.png``), then drives --starts starts of reports/scale's
N = 5 seeds (1500, 1501, ...) for 60 s with the deterministic policy and reports each one's
Ē_g/d* (the mean of the last 20 s, as ``bulletform evaluate``) beside the default network's row
of ``reports/scale/trials.jsonl`` on the same seeds.

    python experiments/marl-ippo/run.py --frames 12000 --out experiments/marl-ippo

With ``--checkpoint-every F`` BenchMARL checkpoints the experiment every F frames under
``--out`` (the last two kept) and ``curve.csv`` grows by a row per iteration as it runs;
``--resume`` takes the run on from its newest checkpoint (weights, optimisers, frame count;
the worlds start afresh), dropping the curve's rows after it, so an interrupted run loses at most
F frames:

    python experiments/marl-ippo/run.py --frames 300000 --frames-per-batch 1200 --checkpoint-every 12000 --resume --out runs/marl-ippo-300k
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from benchmarl.algorithms import IppoConfig
from benchmarl.experiment import Callback, Experiment, ExperimentConfig
from benchmarl.models import CnnConfig
from tensordict import TensorDictBase
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from bulletform.marl.benchmarl_task import BulletformTask
from bulletform.marl.torchrl_env import GROUP, make_torchrl_env

ROOT = Path(__file__).resolve().parents[2]


FIELDS = ["frames", "wall_s", "mean_robot_reward", "mean_formation_error"]


class Curve(Callback):
    """Each iteration: frames so far, wall s (over every invocation), mean robot reward and
    mean E_g/d* collected; each row appended to ``path`` as it comes, after ``rows`` (those of
    earlier invocations)."""

    def __init__(self, path: Path, rows: list[dict]):
        super().__init__()
        self.path, self.rows = path, list(rows)
        self.t0 = time.time() - (float(rows[-1]["wall_s"]) if rows else 0.0)
        with open(path, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=FIELDS)
            writer.writeheader()
            writer.writerows(self.rows)

    def on_batch_collected(self, batch: TensorDictBase):
        err = batch["next", GROUP, "info", "formation_error"].float().mean().item()
        reward = batch["next", GROUP, "reward"].float().mean().item()
        row = {
            "frames": self.experiment.total_frames,
            "wall_s": round(time.time() - self.t0, 1),
            "mean_robot_reward": reward,
            "mean_formation_error": err,
        }
        self.rows.append(row)
        with open(self.path, "a", newline="") as fh:
            csv.DictWriter(fh, fieldnames=FIELDS).writerow(row)


def newest_checkpoint(out: Path) -> tuple[Path, int] | None:
    """The newest BenchMARL checkpoint under ``out`` and its frame count, or None."""
    found = [(int(c.stem.split("_")[-1]), c) for c in out.glob("*/checkpoints/checkpoint_*.pt")]
    if not found:
        return None
    frames, path = max(found)
    return path, frames


def earlier_rows(path: Path, frames: int) -> list[dict]:
    """The rows of ``curve.csv`` up to ``frames`` (those after a checkpoint are redone)."""
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        return [r for r in csv.DictReader(fh) if int(r["frames"]) <= frames]


def cnn_config() -> CnnConfig:
    cnn = CnnConfig.get_from_yaml()  # strided: 100 -> 24 -> 11 -> 5, 800 features
    cnn.cnn_num_cells, cnn.cnn_kernel_sizes, cnn.cnn_strides = [16, 32, 32], [8, 4, 3], [4, 2, 2]
    cnn.cnn_paddings, cnn.mlp_num_cells = [0, 0, 0], [64]
    return cnn


def train(args, out: Path):
    task = BulletformTask.TRIANGULATION.get_task(
        config={"num_robots": 5, "max_steps": args.episode_steps, "reward": "robot"}
    )
    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_frames = args.frames
    cfg.on_policy_collected_frames_per_batch = args.frames_per_batch
    cfg.on_policy_n_envs_per_worker = 2
    cfg.on_policy_minibatch_size = 200
    cfg.on_policy_n_minibatch_iters = 4
    cfg.evaluation, cfg.loggers, cfg.create_json = False, [], False
    cfg.checkpoint_interval = args.checkpoint_every
    cfg.checkpoint_at_end = args.checkpoint_every > 0
    cfg.keep_checkpoints_num = 2
    cfg.save_folder = str(out)
    cfg.sampling_device = cfg.train_device = "cpu"
    if args.lr is not None:
        cfg.lr = args.lr
    newest = newest_checkpoint(out) if args.resume else None
    if newest is not None:
        cfg.restore_file = str(newest[0])
        print(f"resuming from {newest[0]} ({newest[1]} frames)")
    curve = Curve(out / "curve.csv", earlier_rows(out / "curve.csv", newest[1]) if newest else [])
    exp = Experiment(
        task=task,
        algorithm_config=IppoConfig.get_from_yaml(),
        model_config=cnn_config(),
        critic_model_config=cnn_config(),
        seed=args.seed,
        config=cfg,
        callbacks=[curve],
    )
    if args.normalize_advantage:  # BenchMARL builds ClipPPOLoss with normalize_advantage=False
        for loss in exp.losses.values():
            loss.normalize_advantage = True
    exp.run()
    return exp, task, curve.rows


def evaluate(exp, task, seeds: list[int]) -> tuple[list[float], dict[str, float]]:
    """Ē_g/d* (last 20 s of 60 s) of the deterministic policy from each seed's start, and what its
    tanh-Gaussian head did over those rollouts: the mean pre-tanh loc and scale, the largest
    spread of loc across the robots of one step (0: the actions ignore the maps), and the share
    of wheel commands within 0.01 of a bound (saturated)."""
    out, locs, scales, spread, saturated = [], [], [], [], []
    for s in seeds:
        env = make_torchrl_env("triangulation", num_robots=5, max_steps=1200)
        env = TransformedEnv(env, Compose(*task.get_env_transforms(env)))
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            td = env.rollout(1200, policy=exp.policy, tensordict=env.reset(seed=s))
        err = td["next", GROUP, "info", "formation_error"][:, 0].float().numpy().ravel()
        out.append(float(np.mean(err[-400:])))
        loc, scale = td[GROUP, "loc"].float(), td[GROUP, "scale"].float()  # (T, N, 2)
        locs.append(loc.mean().item())
        scales.append(scale.mean().item())
        spread.append((loc.amax(dim=1) - loc.amin(dim=1)).max().item())
        saturated.append((td[GROUP, "action"].abs() > 0.99).float().mean().item())
        env.close()
    head = {
        "mean_loc": float(np.mean(locs)),
        "mean_scale": float(np.mean(scales)),
        "max_loc_spread": float(np.max(spread)),
        "saturated_share": float(np.mean(saturated)),
    }
    return out, head


def dagger_rows(seeds: list[int]) -> dict[int, float]:
    """The default network's Ē_g/d* on those seeds (reports/scale, N = 5, 60 s)."""
    rows = {}
    for line in (ROOT / "reports/scale/trials.jsonl").read_text().splitlines():
        r = json.loads(line)
        if r["controller"] == "triangulation" and r["num_robots"] == 5 and not r.get("start"):
            if r["seed"] in seeds and r["duration_s"] == 60.0:
                rows[r["seed"]] = r["group_error"]
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12000, help="training frames (team steps)")
    ap.add_argument("--frames-per-batch", type=int, default=600, help="frames per IPPO iteration")
    ap.add_argument("--episode-steps", type=int, default=300, help="training episode length")
    ap.add_argument("--starts", type=int, default=5, help="evaluation starts (seeds 1500, ...)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "experiments/marl-ippo")
    ap.add_argument(
        "--checkpoint-every",
        type=int,
        default=0,
        help="checkpoint every this many frames, a multiple of --frames-per-batch (0: never)",
    )
    ap.add_argument("--resume", action="store_true", help="go on from the newest checkpoint")
    ap.add_argument(
        "--normalize-advantage",
        action="store_true",
        help="standardise each mini-batch's advantages in the PPO loss (BenchMARL's IPPO: off)",
    )
    ap.add_argument("--lr", type=float, default=None, help="Adam lr (BenchMARL's default: 5e-5)")
    ap.add_argument("--threads", type=int, default=2, help="torch threads (1 beside other work)")
    args = ap.parse_args()
    if args.checkpoint_every < 0 or args.checkpoint_every % args.frames_per_batch:
        ap.error("--checkpoint-every must be 0 or a multiple of --frames-per-batch")
    if args.threads < 1:
        ap.error("--threads must be >= 1")
    if args.lr is not None and not args.lr > 0:
        ap.error("--lr must be > 0")
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    exp, task, rows = train(args, args.out)
    train_s = float(rows[-1]["wall_s"]) if rows else time.time() - t0  # over every invocation
    rows = [{k: float(v) if k != "frames" else int(v) for k, v in r.items()} for r in rows]
    seeds = [1500 + k for k in range(args.starts)]
    ippo, head = evaluate(exp, task, seeds)
    dagger = dagger_rows(seeds)
    _figure(rows, dagger, args.out / "curve.png")
    lines = [
        "# IPPO (BenchMARL) on the triangulation, 5 robots",
        "",
        f"`python experiments/marl-ippo/run.py --frames {args.frames} --frames-per-batch "
        f"{args.frames_per_batch} --episode-steps {args.episode_steps}{_levers(args)}`: "
        f"{exp.total_frames} frames "
        f'in {train_s / 60:.1f} min of training and collection; reward `reward="robot"`.',
        "",
        "| frames | wall s | mean robot reward | mean E_g/d* of the batch |",
        "|---|---|---|---|",
        *(
            f"| {r['frames']} | {r['wall_s']} | {r['mean_robot_reward']:.3f} | "
            f"{100 * r['mean_formation_error']:.1f} % |"
            for r in rows
        ),
        "",
        "Ē_g/d* (last 20 s of 60 s) from reports/scale's N = 5 starts:",
        "",
        "| seed | IPPO | DAgger default (`reports/scale`) |",
        "|---|---|---|",
        *(
            f"| {s} | {100 * e:.2f} % | {100 * dagger.get(s, float('nan')):.2f} % |"
            for s, e in zip(seeds, ippo, strict=True)
        ),
        "",
        f"Medians: IPPO {100 * statistics.median(ippo):.2f} %, DAgger "
        f"{100 * statistics.median(dagger.values()):.2f} %.",
        "",
        "The deterministic policy's tanh-Gaussian head over those rollouts (pre-tanh units): mean "
        f"loc {head['mean_loc']:.3f}, mean scale {head['mean_scale']:.3f}, largest spread of loc "
        f"across one step's robots {head['max_loc_spread']:.3f} (0: the actions ignore the maps); "
        f"wheel commands within 0.01 of a bound: {100 * head['saturated_share']:.1f} %.",
    ]
    (args.out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def _levers(args) -> str:
    """The command line's options that change IPPO's settings, as typed."""
    out = " --normalize-advantage" if args.normalize_advantage else ""
    return out + (f" --lr {args.lr:g}" if args.lr is not None else "")


def _figure(rows, dagger, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(
        [r["frames"] for r in rows],
        [100 * r["mean_formation_error"] for r in rows],
        "o-",
        label="IPPO, mean E_g/d* collected",
    )
    ax.axhline(
        100 * statistics.median(dagger.values()),
        color="k",
        ls="--",
        label="DAgger default, median Ē_g/d*",
    )
    ax.set_xlabel("frames (team steps)")
    ax.set_ylabel("E_g/d* (%)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
