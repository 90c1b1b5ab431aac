"""DAgger (paper Algorithm 1): collect with the β-mixed policy, aggregate expert labels, fit by MSE.

Everything random in episode ``e`` is seeded from ``(seed, e)``, and a checkpoint is written
atomically after every episode (weights, optimiser, episode, data-set record count, history), so
``--resume`` reproduces an uninterrupted run exactly.
"""

from __future__ import annotations

import json
import math
import resource
import signal
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from bulletform.evaluation.rollout import run_trial
from bulletform.learning.auxiliary import AuxiliaryHead, outputs, uses_aux
from bulletform.learning.batch import draw_one_size, draw_records, mirror_team, team_batch
from bulletform.learning.batchnorm import recompute_batchnorm
from bulletform.learning.collect import (
    Collector,
    collect_episode,
    episode_seed,
)
from bulletform.learning.config import TrainConfig, team_sizes_of
from bulletform.learning.dataset import (
    AggregateDataset,
    MixedTeamDataset,
    TeamDataset,
    describe_priors,
)
from bulletform.policy.checkpoint import (
    atomic_torch_save,
    load_policy,
    mean_weights,
    policy_fingerprint,
    read_checkpoint,
    resolve,
    save_policy,
)
from bulletform.policy.model import FormationPolicy, PolicyConfig
from bulletform.policy.runtime import Policy
from bulletform.policy.sparse_blocks import SparseTrainingForward
from bulletform.tasks import task_class

if TYPE_CHECKING:
    from bulletform.learning.workers import ProcessCollector, RayCollectors

CHECKPOINT = "checkpoint.pt"
POLICY = "policy.pt"
KEPT = "policies"  # policies/ep<e>.pt: the policy after episode e, every keep_every episodes
INIT_POLICY = "init_policy.json"  # provenance of the warm-start weights (TrainConfig.init_policy)
PRIOR_DATA = "prior_data.json"  # the earlier runs' data sets in D and their record counts
TRAIN_FORMAT = "bulletform-train"


def peak_rss_mb() -> float:
    """This process's peak resident memory so far, MB (``ru_maxrss``, KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def kept_policy(run_dir: str | Path, episode: int) -> Path:
    """Where a run keeps the policy of episode ``episode`` (``TrainConfig.keep_every``)."""
    return Path(run_dir) / KEPT / f"ep{episode:04d}.pt"


def mirrored(maps: np.ndarray, act: np.ndarray, flip: np.ndarray):
    """Team snapshots ``maps (T, N, H, W)``, ``act (T, N, 2)`` with the teams where ``flip (T,)``
    is True reflected left-right: every map's columns reversed (body-frame y -> -y) and the two
    wheel speeds swapped. New arrays; the Gabriel graph of a reflected team is the same."""
    maps, act = maps.copy(), act.copy()
    maps[flip] = maps[flip][..., ::-1]
    act[flip] = act[flip][..., ::-1]
    return maps, act


def action_loss(pred: torch.Tensor, target: torch.Tensor, floor: float = 0.0) -> torch.Tensor:
    """Eq. (4) up to the constant 1/2: the MSE of ``pred`` against the labels ``target (B, 2)``;
    with ``floor`` > 0 each row's squared error weighed by 1 / (|u*|² + floor²), the weights
    scaled to mean 1 (``TrainConfig.relative_loss_floor``)."""
    if floor <= 0:
        return F.mse_loss(pred, target)
    w = 1.0 / (target.pow(2).sum(dim=1) + floor**2)
    w = w / w.mean()
    return (w[:, None] * (pred - target).pow(2)).mean()


class _StopFlag:
    """Set by SIGINT/SIGTERM; the trainer finishes the current episode's checkpoint and stops."""

    def __init__(self):
        self.set = False

    def __call__(self, signum, frame):
        self.set = True


class DaggerTrainer:
    def __init__(self, config: TrainConfig, run_dir: str | Path, resume: bool = False):
        self.cfg = config
        self.run_dir = Path(run_dir)
        torch.set_num_threads(config.threads)
        self.collector = Collector(config)  # the in-process pybullet world (workers = 0)
        self.env_kwargs = self.collector.env_kwargs
        self.env = self.collector.env
        self.n = self.collector.n
        self.mobile = self.collector.mobile
        self.workers: RayCollectors | None = None  # started on the first round that needs them
        self.ahead: ProcessCollector | None = None  # collect_ahead's child process, likewise
        # collect_ahead: the weights the round after the last checkpoint is collected with
        self.ahead_weights: dict[str, torch.Tensor] | None = None
        torch.manual_seed(config.seed)
        self.model = FormationPolicy(
            PolicyConfig(hops=config.gnn_hops, aggregation=config.gnn_aggregation)
        )
        self.optim = torch.optim.RMSprop(self.model.parameters(), lr=config.lr)
        # the auxiliary loss's layer, when some stage weighs it (it never ships)
        self.aux = (
            AuxiliaryHead(self.model.config.features, config.lr, config.seed)
            if uses_aux(config)
            else None
        )
        # the learner's forward in training steps: same parameters, same arithmetic up to rounding
        self.train_forward = (
            SparseTrainingForward(self.model)
            if config.fast_learner and not config.bf16
            else self.model
        )
        self.episode = 0
        self.last_aux_loss: float | None = None  # the last update's auxiliary loss, if any
        self.history: list[dict] = []
        ckpt_path = self.run_dir / CHECKPOINT
        if resume:
            self._load(ckpt_path)  # raises if the config may not take the run on
        else:
            if self.run_dir.exists() and any(self.run_dir.iterdir()):
                raise FileExistsError(
                    f"{self.run_dir} already holds a run; use --resume or another --run-dir"
                )
            init = self._init_weights(config.init_policy) if config.init_policy else None
            priors = self._open_priors(None)
            self.run_dir.mkdir(parents=True, exist_ok=True)
            (self.run_dir / PRIOR_DATA).write_text(json.dumps(describe_priors(priors), indent=2))
            if init is not None:
                (self.run_dir / INIT_POLICY).write_text(json.dumps(init, indent=2))
        # the settings in force (a resume may change episodes, threads and later stages)
        (self.run_dir / "config.json").write_text(json.dumps(config.to_dict(), indent=2))
        self._data_start = config.data_set_start(max(self.episode, 1))
        self.data = self._open_data(self._data_start)
        if resume:
            self.data.truncate(self._resume_count)
            path = self.run_dir / PRIOR_DATA
            priors = self._open_priors(json.loads(path.read_text()) if path.is_file() else [])
        # what the updates sample from
        self.D: MixedTeamDataset | AggregateDataset = (
            self.data if config.team_sizes else AggregateDataset(priors, self.data)
        )
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(str(self.run_dir))
        if not resume:
            rows = "\n".join(f"|{k}|{v}|" for k, v in config.to_dict().items())
            self.writer.add_text("hyperparameters", f"|param|value|\n|-|-|\n{rows}")

    def _open_data(self, first_episode: int):
        """The data set that starts at episode ``first_episode``: ``dataset/`` for the run's
        first, ``dataset-ep<e>/`` for a stage with ``new_data_set`` (one part per team size with
        ``team_sizes``; prior_data is refused by the config)."""
        name = "dataset" if first_episode == 1 else f"dataset-ep{first_episode:04d}"
        if self.cfg.team_sizes:
            return MixedTeamDataset(self.run_dir / name, self.cfg.all_team_sizes())
        return TeamDataset(self.run_dir / name, self.n, self.env.landmark_mask)

    def _next_data_set(self, episode: int) -> None:
        """Before episode ``episode``: an empty data set if a stage with ``new_data_set``
        starts there (emptied, if a killed run had begun to fill it); the last one is kept."""
        first = self.cfg.data_set_start(episode)
        if first == self._data_start:
            return
        self.data.flush()
        self.data.close()
        self.data = self._open_data(first)
        self.data.truncate(0)
        self.D = self.data if self.cfg.team_sizes else AggregateDataset([], self.data)
        self._data_start = first

    def _init_weights(self, name_or_path: str) -> dict:
        """Warm start: copy the weights of a policy file or shipped name; returns its provenance."""
        path = resolve(name_or_path)
        init = load_policy(path)
        if init.is_ensemble:
            raise ValueError(
                f"init_policy {name_or_path!r} is an ensemble of {len(init.models)} networks; a warm "
                "start needs a single network's file (e.g. a run's policy.pt)"
            )
        if init.model.config != self.model.config:
            raise ValueError(
                f"init_policy {name_or_path!r}: architecture {init.model.config} differs from "
                f"{self.model.config}"
            )
        self.model.load_state_dict(init.model.state_dict())
        return {"source": str(name_or_path), "sha256": policy_fingerprint(path)}

    def _open_priors(self, recorded: list[dict] | None) -> list[tuple[TeamDataset, int]]:
        """Open ``prior_data`` read-only; a new run takes each one's current record count, a
        resumed run the counts it recorded, so D is the same set however the sources grow."""
        dirs = self.cfg.prior_data_dirs()
        if recorded is not None and [r["path"] for r in recorded] != [str(Path(d)) for d in dirs]:
            raise ValueError(f"--resume: prior_data differs from the run's {PRIOR_DATA}")
        out = []
        for k, d in enumerate(dirs):
            ds = TeamDataset(d, self.n, self.env.landmark_mask, readonly=True)
            out.append((ds, ds.count if recorded is None else int(recorded[k]["records"])))
        return out

    # ---- checkpoints --------------------------------------------------------------------
    def _load(self, path: Path) -> None:
        if not path.is_file():
            raise FileNotFoundError(f"--resume: no checkpoint at {path}")
        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
            if data.get("format") != TRAIN_FORMAT:
                raise ValueError("wrong format")
        except Exception as exc:  # noqa: BLE001
            raise ValueError(
                f"--resume: {path} is corrupt or not a training checkpoint ({exc})"
            ) from exc
        # keys added to TrainConfig after the run started behaved as their defaults
        saved = {**TrainConfig().to_dict(), **data["train_config"]}
        if saved != self.cfg.to_dict():
            diff = {
                k: (saved.get(k), v) for k, v in self.cfg.to_dict().items() if saved.get(k) != v
            }
            allowed = {
                "episodes",
                "threads",
                "eval_every",
                "eval_trials",
                "eval_handover_s",
                "image_every",
                "keep_every",
                "average_kept",  # read once the run ends, from the kept networks
                "batchnorm_batches",  # likewise
                "fast_learner",  # the same updates up to rounding
                "workers",  # the same data for any number of workers
                "ray_address",
            }
            if "stages" in diff and self._only_later_stages_differ(saved, int(data["episode"])):
                allowed.add("stages")
            if set(diff) - allowed:
                raise ValueError(
                    f"--resume: config differs from the run's in {sorted(set(diff) - allowed)}"
                )
        self.model.load_state_dict(data["policy"])
        self.optim.load_state_dict(data["optimizer"])
        if self.aux is not None and "aux" in data:  # else its stage is new: a fresh layer
            self.aux.load_state_dict(data["aux"])
        self.episode = int(data["episode"])
        self.history = json.loads(data["history"])
        self.ahead_weights = data.get("ahead_weights")
        self._resume_count = int(data["dataset_count"])

    def _only_later_stages_differ(self, saved: dict, done: int) -> bool:
        """Whether the saved run's stages and this config's agree on every stage that has begun
        by episode ``done`` (a stage may be added or changed on resume before its start) and
        on the team sizes the data set holds."""
        begun = lambda stages: [s for s in stages if s["start"] <= done]  # noqa: E731
        mine = self.cfg.to_dict()["stages"]
        sizes = team_sizes_of(saved["team_sizes"], saved["stages"])  # the data set's parts
        return begun(saved["stages"]) == begun(mine) and sizes == self.cfg.all_team_sizes()

    def _keep(self) -> None:
        """``policies/ep<e>.pt`` after episode ``e`` if ``keep_every`` asks for it: before the
        round's checkpoint, so a run killed in between redoes the round and rewrites it."""
        if self.cfg.keep_every and self.episode % self.cfg.keep_every == 0:
            (self.run_dir / KEPT).mkdir(exist_ok=True)
            save_policy(kept_policy(self.run_dir, self.episode), self.model, self.metadata())

    def _write_average(self) -> None:
        """``policy.pt`` := the mean of the last ``average_kept`` kept networks (every tensor;
        BatchNorm's ``num_batches_tracked`` the largest), their files and SHA-256 in its
        metadata; a finished run resumed with the key (re)writes it from the same files."""
        k, every = self.cfg.average_kept, self.cfg.keep_every
        paths = [kept_policy(self.run_dir, self.episode - i * every) for i in reversed(range(k))]
        missing = [str(p) for p in paths if not p.exists()]
        if missing:
            raise FileNotFoundError(f"average_kept={k}: kept networks missing: {missing}")
        model = FormationPolicy(self.model.config)
        model.load_state_dict(mean_weights([read_checkpoint(p)["state_dict"] for p in paths]))
        meta = self.metadata()
        meta["weight_average_of"] = [
            {"path": p.relative_to(self.run_dir).as_posix(), "sha256": policy_fingerprint(p)}
            for p in paths
        ]
        if self.cfg.batchnorm_batches:
            meta["batchnorm_recomputed_from_batches"] = self._recompute_batchnorm(model)
        save_policy(self.run_dir / POLICY, model, meta)

    def _recompute_batchnorm(self, model: FormationPolicy) -> int:
        """Re-estimate ``model``'s BatchNorm statistics from ``batchnorm_batches`` mini-batches
        of D drawn as the last stage's updates draw them, from a generator of their own seeded
        with ``seed`` (the episodes' are seeded with ``episode_seed``; the same batches on every
        call, so a finished run taken on with the key rewrites the same network)."""
        stage = self.cfg.at(self.episode)
        records_of = self._mixed().records_of() if stage.batch_by_team_size else None
        rng = np.random.default_rng(self.cfg.seed)
        batches = (
            team_batch(*self._draw_batch(rng, records_of, stage))
            for _ in range(self.cfg.batchnorm_batches)
        )
        return recompute_batchnorm(model, batches)

    def _save(self) -> None:
        count = self.data.flush()
        meta = self.metadata()
        atomic_torch_save(
            {
                "format": TRAIN_FORMAT,
                "version": 1,
                "policy": self.model.state_dict(),
                "optimizer": self.optim.state_dict(),
                "episode": self.episode,
                "dataset_count": count,
                "train_config": self.cfg.to_dict(),
                "history": json.dumps(self.history),
                **({"aux": self.aux.state_dict()} if self.aux is not None else {}),
                **({"ahead_weights": self.ahead_weights} if self.ahead_weights else {}),
            },
            self.run_dir / CHECKPOINT,
        )
        save_policy(self.run_dir / POLICY, self.model, meta)

    def metadata(self) -> dict:
        from bulletform import __version__

        return {
            "task": self.cfg.task,
            "trained_num_robots": list(self.cfg.all_team_sizes()) or self.n,
            "episodes": self.episode,
            "train_config": self.cfg.to_dict(),
            "code_version": __version__,
            "history": self.history[-1] if self.history else None,
            "env_kwargs": dict(self.env_kwargs),
            "prior_data": self.D.describe(),
            "init_policy": (
                json.loads((self.run_dir / INIT_POLICY).read_text())
                if (self.run_dir / INIT_POLICY).is_file()
                else None
            ),
        }

    # ---- Algorithm 1 ------------------------------------------------------------------
    def start(self, episode: int) -> tuple[dict, dict]:
        """The start of ``episode`` in the in-process env (:meth:`Collector.start`)."""
        return self.collector.start(episode)

    def collect(self, episode: int, rng: np.random.Generator) -> dict:
        """Episode ``episode`` in this process, its snapshots straight into the data set."""
        return self.collector.run(episode, rng, self.model, self.data.append)

    def collect_round(self, episodes: list[int]) -> list[tuple[dict, np.random.Generator]]:
        """A round's episodes with the current weights (on the Ray workers if ``workers`` > 0,
        else here, one after the other); their snapshots appended to the data set in episode
        order once all are in. Returns each episode's statistics and generator, in order."""
        cfg = self.cfg
        if cfg.collect_ahead:
            results = self._ahead_result(episodes)
        elif cfg.workers:
            if self.workers is None:
                from bulletform.learning.workers import RayCollectors

                self.workers = RayCollectors(cfg, cfg.workers, cfg.ray_address)
            results = self.workers.run_round(episodes, self.model)
        else:
            results = []
            for e in episodes:
                snaps, stats, state = collect_episode(self.collector, self.model, e)
                arrays = {"maps": snaps.maps, "gso": snaps.gso, "actions": snaps.actions}
                results.append((arrays, stats, state))
        out = []
        for arrays, stats, state in results:
            for m, g, a in zip(arrays["maps"], arrays["gso"], arrays["actions"], strict=True):
                self.data.append(m, g, a)
            rng = np.random.default_rng()
            rng.bit_generator.state = state
            out.append((stats, rng))
        return out

    def _ahead_result(self, episodes: list[int]) -> list[tuple]:
        """``collect_ahead``: the round from the child process; the run's first round, or the
        first after a resume, is submitted here, with the weights its checkpoint recorded."""
        if self.ahead is None:
            from bulletform.learning.workers import ProcessCollector

            self.ahead = ProcessCollector(self.cfg)
        if self.ahead.pending != episodes:
            weights = self.ahead_weights
            self.ahead.submit(episodes, weights if weights is not None else self.model.state_dict())
        return self.ahead.result()

    def _submit_ahead(self, episodes: list[int]) -> None:
        """``collect_ahead``: the next round (``episodes``, none at the run's end or on a stop)
        goes to the child with the weights as they are before this round's updates; they are
        checkpointed with the round, so a resume collects it with the same ones."""
        self.ahead_weights = {k: v.detach().clone() for k, v in self.model.state_dict().items()}
        if episodes and self.ahead is not None:
            self.ahead.submit(episodes, self.ahead_weights)

    def _mixed(self) -> MixedTeamDataset:
        """D of a run with ``team_sizes`` (records of several sizes)."""
        if not isinstance(self.D, MixedTeamDataset):
            raise ValueError("team sizes drawn per batch need a run with team_sizes set")
        return self.D

    def _draw_batch(
        self,
        rng: np.random.Generator,
        records_of: dict[int, np.ndarray] | None = None,
        cfg: TrainConfig | None = None,
    ):
        """One mini-batch's teams, mirrored as ``mirror_augment`` draws, and their mobile masks:
        ``ceil(B / mobile robots)`` records of a single-size run, or for ``team_sizes`` records
        drawn until they hold B mobile robots (:func:`~bulletform.learning.batch.draw_records`),
        or with ``batch_by_team_size`` records of one drawn size
        (:func:`~bulletform.learning.batch.draw_one_size`; ``records_of``: D's records per size;
        ``cfg``: the settings of the episode's stage, default the run's)."""
        cfg = cfg or self.cfg
        if cfg.batch_by_team_size:
            assert records_of is not None, "batch_by_team_size draws from D's records per size"
            idx = draw_one_size(rng, cfg.team_sizes, records_of, cfg.batch_size)
        elif cfg.team_sizes:
            D = self._mixed()
            idx = draw_records(rng, D.count, D.team_size, lambda n: n, cfg.batch_size)
        else:
            teams = max(1, math.ceil(cfg.batch_size / int(self.mobile.sum())))
            idx = np.sort(rng.integers(0, self.D.count, teams))
        records = self.D.get_teams(idx)
        if cfg.mirror_augment:
            flip = rng.random(len(idx)) < 0.5
            records = [mirror_team(r) if f else r for r, f in zip(records, flip, strict=True)]
        masks = [np.ones(len(r[0]), bool) if cfg.team_sizes else self.mobile for r in records]
        return records, masks

    def update(self, rng: np.random.Generator, episode: int | None = None) -> float:
        """Episode ``episode``'s gradient steps (default: the next episode), with its stage's
        settings: learning rate, batch size, updates and team sizes."""
        cfg = self.cfg.at(self.episode + 1 if episode is None else episode)
        aux = self.aux if cfg.aux_loss_weight > 0 else None
        optims = [self.optim] + ([aux.optim] if aux is not None else [])
        for group in (g for o in optims for g in o.param_groups):
            group["lr"] = cfg.lr
        self.model.train()
        losses, aux_losses = [], []
        records_of = self._mixed().records_of() if cfg.batch_by_team_size else None  # D fixed
        for _ in range(cfg.updates_per_episode):
            batch = team_batch(*self._draw_batch(rng, records_of, cfg))
            m, target = batch.mobile, batch.target[batch.mobile]
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.bf16):
                pred, side = outputs(self.train_forward, self.model, batch, aux)
            loss = action_loss(pred.float()[m], target, cfg.relative_loss_floor)
            total = loss
            if side is not None:
                aux_loss = action_loss(side.float()[m], target, cfg.relative_loss_floor)
                total = loss + cfg.aux_loss_weight * aux_loss
                aux_losses.append(aux_loss.item())
            for o in optims:
                o.zero_grad(set_to_none=True)
            total.backward()
            for o in optims:
                o.step()
            losses.append(loss.item())
        self.last_aux_loss = float(np.mean(aux_losses)) if aux_losses else None
        return float(np.mean(losses)) if losses else float("nan")

    def evaluate(self, episode: int) -> dict:
        cfg = self.cfg
        policy = Policy(  # the fused fp32 path that `evaluate` runs (a copy: training goes on)
            self.model.eval(), {"task": cfg.task, "env_kwargs": self.env_kwargs}, fast=True
        )
        any_size = task_class(cfg.task).team_size is None
        sizes = [self.n] + ([cfg.eval_other_num_robots] if any_size else [])
        modes = {"": 0.0}  # tag prefix -> hand-over time (0: the policy drives from the start)
        if cfg.eval_handover_s > 0:
            modes["hold_"] = cfg.eval_handover_s
        out: dict[int, dict[str, float]] = {}
        for n in sizes:
            out[n] = {}
            for tag, handover_s in modes.items():
                trials = [
                    run_trial(
                        cfg.task,
                        policy,
                        n if any_size else None,
                        seed=10_000_000 + s,
                        duration_s=cfg.eval_duration_s,
                        env_kwargs=self.env_kwargs,
                        handover_s=handover_s,
                    )
                    for s in range(cfg.eval_trials)
                ]
                for key, value in (
                    ("success_10", float(np.mean([t["success_10"] for t in trials]))),
                    ("formation_error", float(np.median([t["group_error"] for t in trials]))),
                ):
                    out[n][tag + key] = value
                    self.writer.add_scalar(f"eval/{tag}{key}_N{n}", value, episode)
        return out

    def _log(
        self,
        e: int,
        stats: dict,
        loss: float,
        collect_s: float,
        update_s: float,
        round_samples: int,
        round_episodes: int,
    ) -> None:
        """Episode ``e``'s history row, tensorboard scalars, evaluation and kept policy."""
        cfg = self.cfg
        row = {k: v for k, v in stats.items() if k != "last_obs"}
        row.update(
            episode=e,
            loss=loss,
            collect_s=collect_s,
            update_s=update_s,
            dataset_size=self.data.count,
            prior_records=self.D.prior_count,
            peak_rss_mb=peak_rss_mb(),
        )
        w = self.writer
        w.add_scalar("losses/mse", loss, e)
        if self.last_aux_loss is not None:  # the auxiliary layer's action loss
            row["aux_loss"] = self.last_aux_loss
            w.add_scalar("losses/aux", self.last_aux_loss, e)
        w.add_scalar("charts/beta", stats["beta"], e)
        w.add_scalar("charts/episode_formation_error", stats["formation_error"], e)
        w.add_scalar("charts/episode_length_s", stats["length_s"], e)
        w.add_scalar("charts/dataset_size", self.data.count, e)
        w.add_scalar("charts/dataset_mb", self.data.size_bytes() / 2**20, e)
        w.add_scalar("charts/peak_rss_mb", row["peak_rss_mb"], e)
        w.add_scalar("charts/samples_per_s", stats["samples"] / max(collect_s, 1e-9), e)
        # snapshots per second of the round's collection wall time (all its workers together)
        w.add_scalar(
            "charts/collect_snapshots_per_s",
            round_samples / max(collect_s * round_episodes, 1e-9),
            e,
        )
        w.add_scalar("charts/workers", cfg.workers, e)
        w.add_scalar("charts/updates_per_s", cfg.updates_per_episode / max(update_s, 1e-9), e)
        w.add_scalar("charts/learner_share", stats["learner_share"], e)
        if cfg.image_every and e % cfg.image_every == 0:
            maps = stats["last_obs"]["occupancy"][:4, None].astype(np.float32)
            w.add_images("maps/occupancy", maps, e)
        if (cfg.eval_every and e % cfg.eval_every == 0) or e == cfg.episodes:
            if cfg.eval_trials:
                row["eval"] = {str(k): v for k, v in self.evaluate(e).items()}
        self.history.append(row)
        self._keep()

    def check_stop_after(self, stop_after: int | None) -> None:
        """``ValueError`` unless ``stop_after`` is None or lies after the run's episode and
        before its last."""
        if stop_after is not None and not self.episode < stop_after < self.cfg.episodes:
            raise ValueError(
                f"--stop-after {stop_after} must lie after the run's episode {self.episode} "
                f"and before its last, episodes = {self.cfg.episodes}"
            )

    def train(self, on_checkpoint=None, stop_after: int | None = None) -> dict:
        """Run DAgger episodes until ``cfg.episodes`` (or SIGINT / SIGTERM, after the episode in
        hand); ``on_checkpoint(episode)``, if given, is called after every checkpoint.
        ``stop_after`` stops once that episode is checkpointed (with ``episodes_per_round`` > 1
        at the end of the round that holds it), the config unchanged, so a lever can branch
        from a copy of the run at that episode and the run itself be taken on with ``--resume``."""
        cfg = self.cfg
        self.check_stop_after(stop_after)
        limit = cfg.episodes if stop_after is None else stop_after
        stop = _StopFlag()
        old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
        t0 = time.time()
        bar = tqdm(total=cfg.episodes, initial=self.episode, desc=f"DAgger {cfg.task}", unit="ep")
        try:
            while self.episode < limit and not stop.set:
                first = self.episode + 1
                episodes = list(range(first, min(first + cfg.episodes_per_round, cfg.episodes + 1)))
                self._next_data_set(first)
                tc = time.time()
                if cfg.episodes_per_round == 1 and not (cfg.workers or cfg.collect_ahead):
                    rng = np.random.default_rng([cfg.seed, first])
                    torch.manual_seed(episode_seed(cfg.seed, first))
                    done = [(self.collect(first, rng), rng)]
                else:
                    done = self.collect_round(episodes)
                collect_s = (time.time() - tc) / len(episodes)  # a round's time, shared
                if cfg.collect_ahead:  # the next round is collected during these updates
                    nxt = episodes[-1] + 1
                    last = min(nxt + cfg.episodes_per_round, cfg.episodes + 1)
                    more = not stop.set and nxt <= limit
                    self._submit_ahead(list(range(nxt, last)) if more else [])
                    for stats, _ in done:  # the wait; collect_s is the child's own time
                        stats["wait_s"] = collect_s
                round_samples = sum(stats["samples"] for stats, _ in done)
                for e, (stats, rng) in zip(episodes, done, strict=True):
                    torch.manual_seed(episode_seed(cfg.seed, e))
                    tu = time.time()
                    loss = self.update(rng, e) if self.D.count else float("nan")
                    update_s = time.time() - tu
                    self.episode = e
                    self._log(
                        e,
                        stats,
                        loss,
                        stats.pop("collect_s", collect_s),
                        update_s,
                        round_samples,
                        len(episodes),
                    )
                    bar.set_postfix(
                        beta=f"{stats['beta']:.2f}",
                        loss=f"{loss:.4f}",
                        err=f"{stats['formation_error']:.3f}",
                    )
                    bar.update(1)
                self._save()
                self.writer.flush()
                if on_checkpoint is not None:
                    on_checkpoint(self.episode)
        finally:
            bar.close()
            for s, h in old.items():
                signal.signal(s, h)
        if cfg.average_kept and self.episode == cfg.episodes:
            self._save()  # a finished run taken on with the key records the config it ends with
            self._write_average()
        summary = {
            "episodes": self.episode,
            "train_loop_wall_s": time.time() - t0,
            "dataset_records": self.data.count,
            "prior_records": self.D.prior_count,
            "dataset_mb": self.data.size_bytes() / 2**20,
            "final_loss": self.history[-1]["loss"] if self.history else None,
            "interrupted": stop.set,
        }
        return summary

    def close(self) -> None:
        if self.ahead is not None:
            self.ahead.close()
            self.ahead = None
        if self.workers is not None:
            self.workers.close()
            self.workers = None
        self.writer.close()
        self.data.close()
        if self.D is not self.data:
            self.D.close()
        self.collector.close()
