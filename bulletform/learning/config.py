"""Training configuration: a frozen dataclass whose field docs are the ``--set`` help; TOML maps onto it."""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import get_type_hints

import numpy as np

from bulletform.constants import TRIANGULATION_EXPERTS
from bulletform.experts import GainSchedule
from bulletform.occupancy import MAP_FRAMES
from bulletform.policy.aggregation_gnn import AGGREGATIONS
from bulletform.tasks import TASKS

STAGE_KEYS = (
    "lr",
    "teacher_low_gain",
    "relative_loss_floor",
    "aux_loss_weight",
    "beta_start",
    "beta_decay",
    "beta_every",
    "team_sizes",
    "batch_by_team_size",
    "max_episode_s",
    "early_stop_error",
    "updates_per_episode",
    "batch_size",
    "impairments",
    "impairments_per_episode",
    "clean_episode_share",
    "expert",
    "lattice_start_share",
    "blind_start_share",
)  # the settings a stage of a run may change (none of them changes the network)
STAGE_ONLY_KEYS = ("new_data_set",)
"""keys of a stage that are no setting: ``new_data_set = true`` starts an empty data set at the
stage's first episode (the updates from then on draw only the stage's own snapshots)"""
MAX_TEAM_SIZE = 255  # the mixed-size data set keeps each record's team size in one byte


def team_sizes_of(team_sizes, stages) -> tuple[int, ...]:
    """A run's team sizes followed by each stage's new ones, in order: the parts of its data
    set (:meth:`TrainConfig.all_team_sizes`, also of a saved config's dict)."""
    sizes = list(team_sizes)
    for stage in stages:
        sizes += [n for n in stage.get("team_sizes", ()) if n not in sizes]
    return tuple(sizes)


@dataclass(frozen=True)
class TrainConfig:
    task: str = "triangulation"
    """triangulation, line or circle"""
    num_robots: int = 5
    """team size for triangulation (line and circle have fixed teams of 7); with ``team_sizes``
    the size the in-training evaluation runs"""
    team_sizes: tuple[int, ...] = ()
    """triangulation team sizes drawn per episode, uniformly from this list (a TOML array such as
    [4, 5, 8, 12], repeats weight a size) or inclusive range ("4-12"); each mini-batch then mixes
    whole-team snapshots of different sizes. Empty (the default) = every episode has
    ``num_robots`` robots, as in the paper"""
    batch_by_team_size: bool = False
    """with ``team_sizes``: each mini-batch holds snapshots of one team size, drawn from
    ``team_sizes`` (repeats weight a size), so every size gets its share of the updates however
    many records and robots it has; false = the records are drawn uniformly from D, so the
    updates weigh sizes by their robots in D (a team of 20 fills a batch alone)"""
    episodes: int = 200
    """E, DAgger episodes (paper: 200)"""
    max_episode_s: float = 200.0
    """longest data-collection period of an episode, seconds (paper: 200)"""
    sample_every_s: float = 0.05
    """a data sample every this many seconds (paper: 0.05 = every control step)"""
    early_stop_error: float = 0.05
    """end an episode once the 20 s trailing mean of E_g/d* is below this (paper: 5 %)"""
    beta_start: float = 1.0
    """beta of the first episodes (paper: 1); below 1 suits a warm start, whose learner already drives"""
    beta_decay: float = 0.9
    """beta = beta_start * beta_decay ** floor(e / beta_every) (paper: 0.9)"""
    beta_every: int = 50
    """episodes between beta decays (paper: 50)"""
    lr: float = 1e-4
    """RMSprop learning rate (paper: 1e-4)"""
    relative_loss_floor: float = 0.0
    """0 = the paper's MSE (eq. 4); > 0: each robot's squared action error is weighed by
    1 / (|u*|² + floor²), the weights scaled to mean 1 over the mini-batch, so the small
    commands of a nearly formed team count about as much as the large ones of a scattered one
    (normalised wheel-speed units; 0.05 = 6 cm/s)"""
    aux_loss_weight: float = 0.0
    """0 = off (the paper's loss); > 0: a linear layer on each robot's own CNN feature, before
    the GNN, also regresses the teacher's action, and this weight times its loss (the same
    action loss) joins eq. 4's, so the encoder must carry what the robot's own map says of its
    action. The layer trains beside the network and is not part of the shipped policy."""
    batch_size: int = 16
    """mini-batch B in robot samples (paper: 16); drawn as ceil(B / mobile robots) whole-team snapshots"""
    updates_per_episode: int = 200
    """K, gradient steps after each episode (not given by the paper)"""
    seed: int = 0
    """seeds the starts, the beta coin flips, the mini-batches and the initial weights"""
    threads: int = 2
    """torch CPU threads"""
    bf16: bool = False
    """bfloat16 autocast for the CNN in training and in the learner's rollouts: faster only on a
    CPU with AMX/AVX-512 bf16 units (others emulate it, several times slower than fp32)"""
    eval_every: int = 10
    """evaluate the policy every this many episodes (0 = only at the end)"""
    eval_trials: int = 2
    """random starts per evaluated team size"""
    eval_duration_s: float = 40.0
    """length of each evaluation trial, seconds"""
    eval_other_num_robots: int = 7
    """a team size not trained on, evaluated beside the training size (triangulation only)"""
    eval_handover_s: float = 0.0
    """> 0: each evaluation also runs the hold test on the same starts (the expert drives this
    many seconds, then the policy; ``eval/hold_*`` tags); 0 = off"""
    image_every: int = 10
    """log a few occupancy maps every this many episodes"""
    keep_every: int = 0
    """also keep the policy of every this many episodes as ``policies/ep<e>.pt`` in the run
    directory, so a run's middle can be evaluated later (0 = keep only the last, ``policy.pt``)"""
    average_kept: int = 0
    """0 = ``policy.pt`` is the last episode's network; K >= 2: once the run ends, ``policy.pt``
    is the mean of the last K kept networks (``policies/ep<e>.pt``, ``keep_every`` episodes
    apart, the last at the final episode; BatchNorm statistics averaged alike): one network,
    less at the mercy of its last updates. The checkpoint keeps the last weights."""
    batchnorm_batches: int = 0
    """with ``average_kept``: 0 = the mean network keeps its members' averaged BatchNorm
    statistics; B >= 1: they are re-estimated for its own weights from B mini-batches of the
    run's last data set, drawn as the last stage's updates draw them (seeded by ``seed``;
    ``learning.batchnorm``), the weights untouched"""
    lidar_noise_std_m: float = 0.03
    """LIDAR range noise during training, metres"""
    landmark_body: str = "robot"
    """what landmarks look like to LIDAR: robot (the paper's stationary P3-DX) or beacon (one carrying a drum)"""
    map_frame: str = "body"
    """the maps' axes: body (the paper's egocentric maps) or world (turned by each robot's heading,
    as with a compass; ``occupancy.to_world_frame``; such a map hides the robot's own heading, and
    the line recipe failed on it, ``experiments/line-compass/report/``) or compass (egocentric, with a mark
    on the border towards world +x that gives the heading; ``occupancy.add_compass``; the shipped
    line policy is trained on it, ``train/quick-line-heading.toml``, ``experiments/line-heading-240/report/``)"""
    expert: str = "paper"
    """the triangulation teacher whose labels the learner imitates and that drives β's share:
    paper (eq. (7), the paper's) or lattice (eq. (7) plus an attraction to a fitted lattice patch,
    ``experts.LatticeExpert``, which does not stall in large teams) or switched (eq. (7) for teams
    of up to ``tasks.SWITCH_ABOVE`` = 9 robots, lattice above); triangulation only"""
    init_policy: str = ""
    """start a new run from these weights (a policy file or shipped name) instead of random ones"""
    prior_data: str = ""
    """comma-separated data-set folders of earlier runs (same task and team) aggregated read-only into D"""
    skip_unobservable: bool = False
    """keep a snapshot only if every landmark lies in some mobile robot's map (its expert label
    depends on a landmark no map shows otherwise); default False = the paper, keep all"""
    hidden_start_share: float = 0.0
    """share of episodes (line, circle) whose random start is redrawn until some landmark lies in
    no mobile robot's map at t = 0 (about 36 % of the line's random starts are so); 0 = the paper"""
    blind_start_share: float = 0.0
    """share of episodes whose random start is redrawn until some mobile robot's map holds no
    other robot and no landmark at t = 0 (``occupancy.blind_robots``; about 4 % of the line's
    random starts); 0 = the paper. Its coin is the hidden-start one: hidden + blind <= 1"""
    teacher_low_gain: float = GainSchedule.low
    """K_c of the teacher's labels once E_g/d* has dropped below 5 % in an episode (paper
    section 4.3: 1, then lowered, to 0.5 here, so that the expert does not oscillate); a larger
    value gives a nearly formed team's labels more restoring speed per metre of error, which
    the learner's small errors then move the formation less against (triangulation and circle;
    the line's expert has one gain). 0.5 = the paper's expert"""
    lattice_start_share: float = 0.0
    """share of triangulation episodes (a coin of their own) that start on an exact triangular
    lattice patch of spacing d* (``lattice.lattice_patch``, the hold row's start; headings from
    the episode's seed): data of a formed team that the learner must hold; 0 = the paper"""
    mirror_augment: bool = False
    """mirror each mini-batch team with probability 1/2 (maps' columns reversed, left and right
    wheel speeds swapped): the sensing, tasks and expert are mirror-symmetric (``test_env``), so
    the mirrored label is the expert's for the mirrored world; default False = the paper"""
    gnn_hops: int = 1
    """k of the aggregation GNN: rounds of neighbour exchange per step (1 = the paper's one-hop)"""
    gnn_aggregation: str = "add"
    """how a robot combines its neighbours' features: "add" = eq. 5's sum with the adjacency as
    GSO (the paper's), "mean" = their mean (row-normalised adjacency), the same scale for any
    number of neighbours"""
    fast_learner: bool = True
    """training steps run the CNN's first three blocks only where the maps are not empty
    (``policy/sparse_blocks.py``: the same loss and gradients up to rounding, several times
    faster); false = the plain PyTorch forward and backward. bf16 runs always use the plain path"""
    episodes_per_round: int = 1
    """R, DAgger episodes collected with the same weights before their updates run, in episode
    order (1 = the paper's Algorithm 1: updates after every episode); a round's episodes are what
    ``workers`` run in parallel. Checkpoints are written after every round"""
    workers: int = 0
    """K, Ray workers that collect a round's episodes in parallel, each with its own pybullet
    world (needs ``pip install 'bulletform[ray]'``); 0 = collect in this process. The data set
    and weights do not depend on K"""
    ray_address: str = ""
    """an existing Ray cluster to run the workers on (e.g. ``auto`` on a cluster node, or
    ``ray://head:10001``); empty = start a local Ray with ``workers`` CPUs"""
    collect_ahead: bool = False
    """collect each round in a child process while the learner runs the previous round's
    updates, so a round costs about the larger of its collection and its updates, not their sum
    (with ``threads = 2`` on 2 cores 0.86 times the wall time, docs/training.md); each round is
    then driven by the weights from before the previous round's updates (one round older than
    with false, the run's first two rounds by its initial weights). The data and weights differ
    from false's, but not with timing, and a resumed run equals an unbroken one. Needs
    ``workers = 0``; may not change on resume"""
    impairments: dict = field(default_factory=dict)
    """faults drawn per episode (``docs/impairments.md``): each field a value or a range
    ``[low, high]`` drawn uniformly per episode (step counts as integers), by a generator of its
    own ``(seed, episode, 3)``; e.g. ``{lidar_noise_std_m = [0.0, 0.2], packet_loss = [0.0,
    0.4]}``. The labels stay the expert's on true positions and the updates use fresh messages:
    communication faults shape the states visited. {} = none (the paper)"""
    impairments_per_episode: int = 0
    """k > 0: each episode draws only k of the ranged ``impairments`` fields (chosen uniformly
    without replacement by the episode's impairment generator, then drawn from their ranges), the
    others left off, so that an episode holds one kind of fault at a time as the robustness
    protocol does; fixed (non-range) fields always apply. 0 = every field in every episode"""
    clean_episode_share: float = 0.0
    """share of episodes run with no impairments at all, drawn per episode by a generator of its
    own ``(seed, episode, 4)`` (the others' draws are as without it); 0 = every episode impaired"""
    stages: tuple = ()
    """a curriculum inside one run: TOML ``[[stages]]`` tables, each with ``start`` (its first
    episode, 2..episodes, strictly increasing) and keys of ``STAGE_KEYS`` that replace the
    settings from that episode on (a stage builds on the one before it). A stage that sets any
    ``beta_*`` key restarts β's decay at its first episode; ``new_data_set = true`` starts an
    empty data set there (as a new trainer run warm-started from the last weights would, but
    with the optimiser's state kept). Empty (the default) = one stage"""
    beta_origin: int = 0
    """the episode before the one β's decay counts from (set by :meth:`at` to ``start - 1`` for a
    stage that sets ``beta_*``, so the stage's schedule is a new run's; 0 = the run's start, as in
    the paper)"""
    extra: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "team_sizes", tuple(self.team_sizes))
        object.__setattr__(
            self, "stages", tuple(self.stages) if isinstance(self.stages, list) else self.stages
        )
        bad = [k for k, ok in self._checks().items() if not ok]
        if bad:
            raise ValueError("impossible value for " + ", ".join(self._named(k) for k in bad))
        check_impairment_ranges(self.impairments, self.bf16, self.max_episode_s)
        self._check_stages()

    def _checks(self) -> dict[str, bool]:
        """Every key's own check (True = a possible value)."""
        task = TASKS.get(self.task)
        return {
            "task": task is not None,
            "num_robots": self.num_robots >= 2,
            "team_sizes": all(
                isinstance(n, int) and not isinstance(n, bool) and 2 <= n <= MAX_TEAM_SIZE
                for n in self.team_sizes
            )
            and (not self.team_sizes or (task is not None and task.team_size is None)),
            "batch_by_team_size": not self.batch_by_team_size or bool(self.team_sizes),
            "episodes": self.episodes >= 1,
            "max_episode_s": self.max_episode_s > 0,
            "sample_every_s": self.sample_every_s > 0,
            "beta_start": 0.0 <= self.beta_start <= 1.0,
            "beta_decay": 0.0 <= self.beta_decay <= 1.0,
            "beta_every": self.beta_every >= 1,
            "lr": self.lr > 0,
            "batch_size": self.batch_size >= 1,
            "relative_loss_floor": self.relative_loss_floor >= 0,
            "aux_loss_weight": self.aux_loss_weight >= 0,
            "updates_per_episode": self.updates_per_episode >= 0,
            "threads": self.threads >= 1,
            "eval_every": self.eval_every >= 0,
            "eval_trials": self.eval_trials >= 0,
            "eval_duration_s": self.eval_duration_s > 0,
            "eval_other_num_robots": self.eval_other_num_robots >= 2,
            "eval_handover_s": 0.0 <= self.eval_handover_s < self.eval_duration_s,
            "image_every": self.image_every >= 0,
            "keep_every": self.keep_every >= 0,
            "average_kept": self.average_kept == 0
            or (
                self.average_kept >= 2
                and self.keep_every >= 1
                and self.episodes % self.keep_every == 0
                and self.average_kept * self.keep_every <= self.episodes
            ),
            "batchnorm_batches": self.batchnorm_batches == 0
            or (self.batchnorm_batches >= 1 and self.average_kept >= 2),
            "lidar_noise_std_m": self.lidar_noise_std_m >= 0,
            "landmark_body": self.landmark_body in ("robot", "beacon"),
            "map_frame": self.map_frame in MAP_FRAMES,
            "expert": self.expert in (task.teachers if task is not None else ("paper",)),
            "hidden_start_share": 0.0 <= self.hidden_start_share <= 1.0
            and (
                self.hidden_start_share == 0.0 or (task is not None and task.team_size is not None)
            ),
            "blind_start_share": 0.0 <= self.blind_start_share
            and self.hidden_start_share + self.blind_start_share <= 1.0,
            "teacher_low_gain": self.teacher_low_gain > 0
            and (self.teacher_low_gain == GainSchedule.low or self.task != "line"),
            "lattice_start_share": 0.0 <= self.lattice_start_share <= 1.0
            and (self.lattice_start_share == 0.0 or (task is not None and task.team_size is None)),
            "gnn_hops": 0 <= self.gnn_hops <= 4,
            "gnn_aggregation": self.gnn_aggregation in AGGREGATIONS,
            "episodes_per_round": self.episodes_per_round >= 1,
            "workers": self.workers >= 0,
            "ray_address": not self.ray_address or self.workers > 0,
            "collect_ahead": not (self.collect_ahead and self.workers > 0),
            "prior_data": not (self.prior_data and self.team_sizes),
            "impairments": isinstance(self.impairments, dict),
            "impairments_per_episode": isinstance(self.impairments, dict)
            and 0
            <= self.impairments_per_episode
            <= sum(_is_range(v) for v in self.impairments.values()),
            "clean_episode_share": 0.0 <= self.clean_episode_share <= 1.0,
        }

    def _named(self, key: str) -> str:
        """``key=value`` of a refused key, with the values it may take where they are few or
        the rule it breaks where it depends on other keys."""
        rules = {
            "average_kept": "0, or K >= 2 with keep_every dividing episodes and K * keep_every <= episodes",
            "batchnorm_batches": "0, or B >= 1 with average_kept >= 2",
            "collect_ahead": "needs workers = 0",
        }
        choices = {
            "task": ("triangulation", "line", "circle"),
            "landmark_body": ("robot", "beacon"),
            "map_frame": MAP_FRAMES,
            "expert": TRIANGULATION_EXPERTS,
            "gnn_aggregation": AGGREGATIONS,
        }
        if key in choices:
            return f"{key}={getattr(self, key)!r} (one of {', '.join(map(str, choices[key]))})"
        return f"{key}={getattr(self, key)!r}" + (f" ({rules[key]})" if key in rules else "")

    def _check_stages(self) -> None:
        """``ValueError`` naming the stage and the key for a stage list that is empty, out of
        order, names a key no stage may change, or gives a value the config refuses."""
        if not self.stages:
            return
        if not isinstance(self.stages, tuple) or not all(isinstance(s, dict) for s in self.stages):
            raise ValueError("stages: expected a list of tables ([[stages]] in TOML)")
        last = 1
        for k, stage in enumerate(self.stages, 1):
            start = stage.get("start")
            if not isinstance(start, int) or isinstance(start, bool):
                raise ValueError(f"stage {k}: needs start = <its first episode>, got {start!r}")
            if not last < start <= self.episodes:
                raise ValueError(
                    f"stage {k}: start = {start} must lie after the previous stage's start "
                    f"({last}) and at most episodes = {self.episodes}"
                )
            last = start
            bad = sorted(set(stage) - {"start"} - set(STAGE_KEYS) - set(STAGE_ONLY_KEYS))
            if bad:
                raise ValueError(
                    f"stage {k}: key(s) {', '.join(bad)} cannot change within a run; "
                    f"a stage may set: start, {', '.join(STAGE_KEYS + STAGE_ONLY_KEYS)}"
                )
            self._check_new_data_set(k, stage)
            if "team_sizes" in stage and not self.team_sizes:
                raise ValueError(
                    f"stage {k}: team_sizes needs team_sizes in the run's own settings too "
                    "(the data set is then kept per team size)"
                )
        for k in range(1, len(self.stages) + 1):
            try:
                self.at(self.stages[k - 1]["start"])
            except ValueError as exc:
                raise ValueError(
                    f"stage {k} (start = {self.stages[k - 1]['start']}): {exc}"
                ) from None

    def _check_new_data_set(self, k: int, stage: dict) -> None:
        """``ValueError`` for a stage's ``new_data_set`` that is no bool, that would drop
        ``prior_data``, or that starts inside a round of ``episodes_per_round`` episodes."""
        if "new_data_set" not in stage:
            return
        if not isinstance(stage["new_data_set"], bool):
            raise ValueError(f"stage {k}: new_data_set must be true or false")
        if stage["new_data_set"] and self.prior_data:
            raise ValueError(f"stage {k}: new_data_set cannot be combined with prior_data")
        if stage["new_data_set"] and (stage["start"] - 1) % self.episodes_per_round:
            raise ValueError(
                f"stage {k}: new_data_set at start = {stage['start']} must begin a round of "
                f"episodes_per_round = {self.episodes_per_round} episodes"
            )

    def data_set_start(self, episode: int) -> int:
        """The first episode of the data set that episode ``episode`` adds to and draws from:
        1, or the start of the last stage by then with ``new_data_set = true``."""
        first = 1
        for stage in self.stages:
            if stage["start"] <= episode and stage.get("new_data_set"):
                first = stage["start"]
        return first

    def at(self, episode: int) -> TrainConfig:
        """The settings of DAgger episode ``episode``: this config with the ``stages`` that
        have started by then applied in order (itself when it has no stages)."""
        if not self.stages:
            return self
        values = {}
        for stage in self.stages:
            if stage["start"] > episode:
                break
            values.update(
                {k: v for k, v in stage.items() if k != "start" and k not in STAGE_ONLY_KEYS}
            )
            if any(k.startswith("beta_") for k in stage):
                values["beta_origin"] = stage["start"] - 1  # its first episode is β's episode 1
        if not values:
            return replace(self, stages=())
        return replace(self, stages=(), **values)

    def all_team_sizes(self) -> tuple[int, ...]:
        """Every team size some stage draws (the run's data set holds one part per size)."""
        return team_sizes_of(self.team_sizes, self.stages)

    def episode_num_robots(self, episode: int) -> int:
        """The team size of DAgger episode ``episode``: ``num_robots``, or with ``team_sizes`` one
        of them drawn by a generator of its own, ``(seed, episode, 2)``, so the other draws of
        the episode (start, β coins, mini-batches) are those of a single-size run."""
        if not self.team_sizes:
            return self.num_robots
        k = np.random.default_rng([self.seed, episode, 2]).integers(len(self.team_sizes))
        return int(self.team_sizes[k])

    def episode_impairments(self, episode: int) -> dict:
        """The impairments of DAgger episode ``episode``: each range drawn uniformly (integers
        for integer fields) by ``default_rng([seed, episode, 3])``, in the fields' order; with
        ``impairments_per_episode = k`` only k ranged fields, chosen first by the same generator;
        none in a ``clean_episode_share`` of the episodes."""
        if self.clean_episode_share and (
            np.random.default_rng([self.seed, episode, 4]).uniform() < self.clean_episode_share
        ):
            return {}
        rng = np.random.default_rng([self.seed, episode, 3])
        names = sorted(self.impairments)
        if self.impairments_per_episode:
            ranged = [n for n in names if _is_range(self.impairments[n])]
            chosen = set(rng.choice(ranged, self.impairments_per_episode, replace=False).tolist())
            names = [n for n in names if n in chosen or not _is_range(self.impairments[n])]
        out: dict[str, object] = {}
        for name in names:
            value = self.impairments[name]
            if _is_range(value):
                lo, hi = value
                if isinstance(lo, int) and isinstance(hi, int):
                    out[name] = int(rng.integers(lo, hi + 1))
                else:
                    out[name] = float(rng.uniform(lo, hi))
            else:
                out[name] = value
        return out

    def beta(self, episode: int) -> float:
        """Probability of following the expert in episode ``episode`` (1-based), paper sec. 4.4."""
        return self.beta_start * self.beta_decay ** (
            (episode - self.beta_origin) // self.beta_every
        )

    def prior_data_dirs(self) -> list[str]:
        """The ``prior_data`` folders, in order."""
        return [d.strip() for d in self.prior_data.split(",") if d.strip()]

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("extra")
        d["team_sizes"] = list(self.team_sizes)
        d["stages"] = [
            {k: list(v) if k == "team_sizes" else v for k, v in s.items()} for s in self.stages
        ]
        return d

    @classmethod
    def field_docs(cls) -> dict[str, str]:
        import ast
        import inspect

        src = ast.parse(inspect.getsource(cls))
        cls_def = src.body[0]
        assert isinstance(cls_def, ast.ClassDef)
        body = cls_def.body
        docs: dict[str, str] = {}
        for a, b in zip(body, body[1:], strict=False):
            if (
                isinstance(a, ast.AnnAssign)
                and isinstance(a.target, ast.Name)
                and isinstance(b, ast.Expr)
                and isinstance(b.value, ast.Constant)
                and isinstance(b.value.value, str)
            ):
                docs[a.target.id] = b.value.value
        return docs


def _is_range(value) -> bool:
    return (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    )


RANGED = (
    "lidar_noise_std_m",
    "ray_dropout",
    "spurious_rate",
    "map_latency_steps",
    "wheel_noise_std_mps",
    "wheel_bias_std_mps",
    "packet_loss",
    "packet_loss_burst_steps",
    "message_latency_steps",
)  # the impairments a training range may draw


def check_impairment_ranges(ranges: dict, bf16: bool, duration_s: float) -> None:
    """``ValueError`` naming ``impairments.<field>`` for an unknown field, a reversed range, or
    an end of a range that is no valid impairment; communication faults need the fp32 learner."""
    from bulletform.impairments import Impairments

    for name, value in ranges.items():
        if _is_range(value):
            if value[1] < value[0]:
                raise ValueError(f"impairments.{name}: range {value} runs backwards")
            if name not in RANGED:
                raise ValueError(f"impairments.{name} takes no range; ranges: {', '.join(RANGED)}")
    ranged = [k for k, v in ranges.items() if _is_range(v)]
    for ends in itertools.product((0, 1), repeat=len(ranged)):  # every corner of the box
        point = dict(ranges)
        point.update({k: ranges[k][e] for k, e in zip(ranged, ends, strict=True)})
        Impairments.from_any(point, duration_s=duration_s)
    comm = any(
        (max(v) if _is_range(v) else v) > 0
        for k, v in ranges.items()
        if k in ("packet_loss", "message_latency_steps")
    )
    if comm and bf16:
        raise ValueError(
            "impairments: communication faults need bf16 = false (the fp32 learner acts on the "
            "messages it holds)"
        )


def parse_team_sizes(name: str, value) -> tuple[int, ...]:
    """``[4, 5, 12]``, ``"4,5,12"`` or the inclusive range ``"4-12"`` → a tuple of team sizes;
    an empty list, a reversed range or anything else → ``ValueError`` naming ``name``."""
    if isinstance(value, str):
        text = value.strip().strip("[]").strip()
        lo, dash, hi = text.replace(" ", "").partition("-")
        try:
            if dash:
                if int(hi) < int(lo):
                    raise ValueError
                value = list(range(int(lo), int(hi) + 1))
            else:
                value = [int(v) for v in text.replace(",", " ").split()]  # "4,6" or "4 6"
        except ValueError:
            raise ValueError(
                f"config key {name!r}: expected a list of team sizes or a range like '4-12', "
                f"got {value!r}"
            ) from None
    if (
        not isinstance(value, (list, tuple))
        or not value
        or any(not isinstance(v, int) or isinstance(v, bool) for v in value)
    ):
        raise ValueError(
            f"config key {name!r}: expected a non-empty list of integer team sizes, got {value!r}"
        )
    bad = [v for v in value if not 2 <= v <= MAX_TEAM_SIZE]
    if bad:
        raise ValueError(
            f"config key {name!r}: team sizes must lie in [2, {MAX_TEAM_SIZE}], got {bad}"
        )
    return tuple(value)


def _coerce(name: str, value, typ):
    if name == "stages":
        return _coerce_stages(value)
    if name == "team_sizes":
        return parse_team_sizes(name, value)
    if name == "impairments":
        if isinstance(value, str):
            import json

            try:
                value = json.loads(value)
            except json.JSONDecodeError as exc:
                raise ValueError(f"config key 'impairments': not JSON ({exc})") from None
        if not isinstance(value, dict):
            raise ValueError(f"config key 'impairments': expected a table, got {value!r}")
        return value
    if typ is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0"):
            return value.lower() in ("true", "1")
    elif typ is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lstrip("-").isdigit():
            return int(value)
    elif typ is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                pass
    elif typ is str and isinstance(value, str):
        return value
    raise ValueError(f"config key {name!r}: expected {typ.__name__}, got {value!r}")


def make_config(values: dict) -> TrainConfig:
    """Build a :class:`TrainConfig`, rejecting unknown keys and wrong types by name."""
    hints = get_type_hints(TrainConfig)
    known = {f.name for f in fields(TrainConfig)} - {"extra"}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown config key(s): {', '.join(unknown)}")
    return TrainConfig(**{k: _coerce(k, v, hints[k]) for k, v in values.items()})


def _coerce_stages(value) -> tuple[dict, ...]:
    """TOML ``[[stages]]`` → a tuple of stage dicts with their values typed as the fields'."""
    if isinstance(value, str):
        raise ValueError("config key 'stages': set stages in the TOML file ([[stages]]), not --set")
    if not isinstance(value, (list, tuple)) or not value:
        raise ValueError(
            "config key 'stages': expected a non-empty list of tables ([[stages]] with start = "
            f"<first episode> and the keys it changes), got {value!r}"
        )
    hints = get_type_hints(TrainConfig)
    out = []
    for k, stage in enumerate(value, 1):
        if not isinstance(stage, dict):
            raise ValueError(f"stage {k}: expected a table, got {stage!r}")
        typed = {}
        for key, v in stage.items():
            if key == "start" or key not in hints:
                typed[key] = v  # checked, with the stage named, by TrainConfig
                continue
            try:
                typed[key] = _coerce(key, v, hints[key])
            except ValueError as exc:
                raise ValueError(f"stage {k}: {exc}") from None
        out.append(typed)
    return tuple(out)


def load_config(path: str | Path, overrides: list[str] | None = None) -> TrainConfig:
    """Read a TOML recipe (flat keys, ``extends`` resolved by :func:`~bulletform.recipes.read_recipe`,
    ``[[stages]]``) and apply ``key=value`` overrides."""
    from bulletform.recipes import read_recipe

    values = read_recipe(path)
    for item in overrides or []:
        if "=" not in item:
            raise ValueError(f"--set expects key=value, got {item!r}")
        k, v = item.split("=", 1)
        values[k.strip()] = v.strip()
    return make_config(values)
