"""Evaluation protocol: a TOML config → a list of trials, run in worker processes, results streamed to disk.

Each trial has its own seed (``base_seed + index``), so results do not depend on the number of
workers. Trials run in local worker processes or, with ``backend="ray"``, as Ray tasks on a
cluster (each task returns its result and episode record to the driver, which writes them).
Finished trials are appended to ``trials.jsonl`` as they complete; ``--resume`` skips them,
except learned trials whose policy file has changed since (each row records the SHA-256 of its
weights), so a report never mixes two versions of a policy.
"""

from __future__ import annotations

import json
import re
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from tqdm import tqdm

from bulletform.constants import DT_S
from bulletform.machine import cpu_isa, cpu_model
from bulletform.policy.checkpoint import policy_fingerprint  # noqa: F401  (also re-exported)
from bulletform.tasks import task_class

PAPER_SIZES = [4, 5, 6, 7, 8, 9]


@dataclass(frozen=True)
class Trial:
    group: str  # "table2", "scalability", "shapes"
    task: str
    controller: (
        str  # "expert", "modular", "modular-fixed" (BUILTIN_CONTROLLERS) or a policy name/path
    )
    num_robots: int | None
    seed: int
    duration_s: float
    record: bool = False
    animate: bool = False  # also render the episode for episode.gif (not part of the key)
    handover_s: float = 0.0  # > 0: the expert drives until then, the policy after (a hold test)
    forward_deadband: float = 0.0  # > 0: the policy's forward dead band (Policy)
    action_smoothing: float = 0.0  # > 0: the policy's command filter (Policy)
    expert: str = "paper"  # the triangulation teacher of an expert trial (env keyword ``expert``)
    impairments: str = ""  # JSON of the env keyword ``impairments`` ("" = none)
    start: str = ""  # "" = the seed's random start; "lattice" = an exact triangulation (hold row)
    rosbag: str = (
        ""  # with record: also write the episode as a rosbag2 folder here (not in the key)
    )

    @property
    def key(self) -> str:
        key = f"{self.group}|{self.task}|{self.controller}|{self.num_robots}|{self.seed}|{self.duration_s}"
        key += f"|handover{self.handover_s}" if self.handover_s else ""
        key += f"|expert-{self.expert}" if self.expert != "paper" else ""
        key += f"|impairments{self.impairments}" if self.impairments else ""
        key += f"|start-{self.start}" if self.start else ""
        key += f"|smoothing{self.action_smoothing}" if self.action_smoothing else ""
        return key + (f"|deadband{self.forward_deadband}" if self.forward_deadband else "")


_PROTOCOL_KEYS = {
    "trials",
    "duration_s",
    "sizes",
    "expert_sizes",
    "scalability_sizes",
    "scalability_trials",
    "shape_trials",
    "base_seed",
    "policies",
    "record_first",
    "animation",
}

BUILTIN_CONTROLLERS = (
    "expert",
    "modular",
    "modular-fixed",
)  # controllers that are not a policy file
MODULAR_OFFSET = (
    "range-table-2026-12-23"  # recorded in "modular" rows: rows without it ran the fixed offset
)
ANIMATION_EVERY = 10  # control steps between GIF frames (10 x DT_S = 0.5 s)


def load_protocol(path: str | Path) -> dict:
    """A protocol TOML with its ``extends`` chain resolved (:func:`bulletform.recipes.read_recipe`)."""
    from bulletform.recipes import read_recipe

    cfg = read_recipe(path)
    if cfg.get("kind", "paper") not in ("paper", "scale", "robustness"):
        raise ValueError(
            f"{path}: kind must be 'paper' (the default), 'scale' or 'robustness', "
            f"got {cfg['kind']!r}"
        )
    if cfg.get("kind") in ("scale", "robustness"):  # checked by their build_*_trials
        return cfg
    unknown = set(cfg) - _PROTOCOL_KEYS
    if unknown:
        raise ValueError(f"{path}: unknown protocol key(s) {sorted(unknown)}")
    return cfg


def build_trials(cfg: dict) -> list[Trial]:
    trials_per = int(cfg.get("trials", 100))
    dur = float(cfg.get("duration_s", 60.0))
    seed0 = int(cfg.get("base_seed", 1000))
    pol = {
        "triangulation": "triangulation",
        "line": "line",
        "circle": "circle",
        **cfg.get("policies", {}),
    }
    if trials_per < 1 or dur <= 0:
        raise ValueError("trials must be >= 1 and duration_s > 0")
    out = []
    sizes = list(cfg.get("sizes", PAPER_SIZES))
    gif_n = 5 if 5 in sizes else (sizes[0] if sizes else None)
    for n in sizes:
        for s in range(trials_per):
            rec = s == 0 and bool(cfg.get("record_first", True))
            gif = s == 0 and n == gif_n and bool(cfg.get("animation", True))
            out.append(
                Trial(
                    "table2",
                    "triangulation",
                    pol["triangulation"],
                    n,
                    seed0 + 100 * n + s,
                    dur,
                    rec,
                    gif,
                )
            )
    for n in cfg.get("expert_sizes", PAPER_SIZES):
        for s in range(trials_per):
            out.append(
                Trial("table2", "triangulation", "expert", n, seed0 + 100 * n + s, dur, s == 0)
            )
    for n in cfg.get("scalability_sizes", [12, 16, 20]):
        for s in range(int(cfg.get("scalability_trials", trials_per))):
            out.append(
                Trial(
                    "scalability",
                    "triangulation",
                    pol.get("scalability", pol["triangulation"]),
                    n,
                    seed0 + 100 * n + s,
                    dur,
                )
            )
    for task in ("line", "circle"):
        for s in range(int(cfg.get("shape_trials", trials_per))):
            for ctrl in (pol[task], "expert"):
                out.append(Trial("shapes", task, ctrl, None, seed0 + 50_000 + s, dur, s == 0))
    return out


_POLICIES: dict = {}


def run_one(trial: Trial) -> tuple[dict, object, object]:
    """Worker entry: run one trial; policies are loaded once per process.

    Returns the result row, the episode record (or None) and the GIF frames (or None); the
    caller writes the files.
    """
    import torch

    from bulletform.evaluation.rollout import run_trial

    torch.set_num_threads(1)
    extra: dict[str, Any] = {"cpu": cpu_model(), "cpu_isa": cpu_isa()}
    controller = _controller_of(trial, extra)
    env_kwargs = getattr(controller, "env_kwargs", {})
    if controller == "expert" and trial.expert != "paper":  # "paper" is run_trial's default
        if trial.expert not in task_class(trial.task).teachers:
            raise ValueError(f"expert={trial.expert!r} is a triangulation teacher")
        env_kwargs = {"expert": trial.expert}
    if trial.impairments:
        env_kwargs = {**env_kwargs, "impairments": json.loads(trial.impairments)}
    if env_kwargs:
        extra["env_kwargs"] = env_kwargs
    extra["physics"] = _physics_of(env_kwargs)
    res = run_trial(
        trial.task,
        controller,
        trial.num_robots,
        trial.seed,
        trial.duration_s,
        record=trial.record,
        env_kwargs=env_kwargs,
        render_every=ANIMATION_EVERY if trial.animate else 0,
        handover_s=trial.handover_s,
        start=trial.start,
        rosbag=trial.rosbag or None,
    )
    rec, frames = res.pop("record", None), res.pop("frames", None)
    return {**asdict(trial), **res, **extra, "key": trial.key}, rec, frames


def _controller_of(trial: Trial, extra: dict) -> Any:
    """The trial's controller: ``"expert"``, a modular baseline or a loaded policy (cached per
    process and weights file); what identifies it goes into ``extra``."""
    from bulletform.policy.checkpoint import load_policy

    controller: Any = "expert"
    if trial.controller in ("modular", "modular-fixed"):
        from bulletform.modular import CENTRE_OFFSET_M, ModularController

        if not task_class(trial.task).modular_baseline:
            raise ValueError("the modular baseline forms the triangulation only")
        if trial.controller == "modular":
            controller = ModularController()
            extra["modular_offset"] = MODULAR_OFFSET
        else:  # the baseline as it was before 2026-12-23: one offset for every range
            controller = ModularController(centre_offset_m=CENTRE_OFFSET_M)
    elif trial.controller != "expert":
        extra["policy_sha256"] = policy_fingerprint(trial.controller)
        # a rewritten file is reloaded
        stages = (trial.forward_deadband, trial.action_smoothing)
        cache_key = (trial.controller, extra["policy_sha256"], *stages)
        if cache_key not in _POLICIES:
            _POLICIES[cache_key] = load_policy(
                trial.controller,
                fast=True,
                forward_deadband=trial.forward_deadband,
                action_smoothing=trial.action_smoothing,
            )
        controller = _POLICIES[cache_key]
        if trial.forward_deadband:
            extra["forward_deadband"] = trial.forward_deadband
        if trial.action_smoothing:
            extra["action_smoothing"] = trial.action_smoothing
        if controller.task not in (None, trial.task):
            raise ValueError(
                f"policy {trial.controller!r} was trained for {controller.task!r}, not {trial.task!r}"
            )
    return controller


def record_name(row: dict) -> str:
    """The episode file of a recorded trial: one per controller, so two teachers or two policies
    on the same start never share one ("expert-lattice", "learned" for the task's shipped
    policy, "learned-<policy>" for any other)."""
    ctrl = row["controller"]
    if ctrl in BUILTIN_CONTROLLERS:
        who = ctrl
        if ctrl == "expert" and row.get("expert", "paper") != "paper":
            who += f"-{row['expert']}"
    elif ctrl == row["task"]:
        who = "learned"
    else:
        who = "learned-" + re.sub(r"[^A-Za-z0-9]+", "-", ctrl).strip("-")
    return f"{row['group']}_{row['task']}_{who}_N{row['num_robots']}_s{row['seed']}.npz"


def rosbag_name(trial: Trial) -> str:
    """The rosbag2 folder of a recorded trial, beside its ``.npz``: ``<record stem>-rosbag``."""
    row = asdict(trial)
    row["num_robots"] = trial.num_robots or task_class(trial.task).team_size
    return record_name(row).removesuffix(".npz") + "-rosbag"


def _save_record(row: dict, rec, records_dir: Path) -> dict:
    if rec is not None:
        name = record_name(row)
        rec.save(records_dir / name)
        row["record"] = name
    return row


def _local_results(todo: list[Trial], workers: int):
    if workers == 1:
        yield from (run_one(t) for t in todo)
        return
    with ProcessPoolExecutor(workers) as pool:
        futures = [pool.submit(run_one, t) for t in todo]
        for f in as_completed(futures):
            yield f.result()


def _ray_results(todo: list[Trial], workers: int, address: str | None):
    """Each trial a Ray task (1 CPU). ``address=None`` starts a local Ray with ``workers`` CPUs."""
    try:
        import ray
    except ImportError as e:
        raise RuntimeError("the ray backend needs Ray: pip install 'bulletform[ray]'") from e
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=1)(run_one)
        pending = [task.remote(t) for t in todo]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield ray.get(ready[0])
    finally:
        if started:
            ray.shutdown()


def check_policies(trials: list[Trial]) -> None:
    """Fail before anything runs when a policy is missing or trained for another task."""
    from bulletform.policy.checkpoint import load_policy

    policies = {(t.controller, t.task) for t in trials if t.controller not in BUILTIN_CONTROLLERS}
    for name, task in sorted(policies):
        pol = load_policy(name)
        if pol.task not in (None, task):
            raise ValueError(f"policy {name!r} was trained for {pol.task!r}, not {task!r}")


def _physics_of(env_kwargs: dict) -> str:
    """The physics signature (settings and URDFs) a trial with these env kwargs runs on."""
    from bulletform.sim.world import PHYSICS_HZ, SOLVER_ITERATIONS, physics_signature

    return physics_signature(
        env_kwargs.get("physics_hz", PHYSICS_HZ),
        env_kwargs.get("solver_iterations", SOLVER_ITERATIONS),
    )


def _still_valid(row: dict, fingerprints: dict[str, str]) -> bool:
    """A finished row can be reused if it ran on today's physics and URDFs (rows from before the
    ``physics`` field ran on older ones) and is an expert trial or ran with today's weights."""
    if row.get("physics") != _physics_of(row.get("env_kwargs") or {}):
        return False
    ctrl = row.get("controller")
    if ctrl == "modular" and row.get("modular_offset") != MODULAR_OFFSET:
        return False  # the modular baseline of an earlier calibration
    return ctrl in BUILTIN_CONTROLLERS or (
        ctrl in fingerprints and row.get("policy_sha256") == fingerprints[ctrl]
    )


def _finished(path: Path, trials: list[Trial]) -> tuple[dict[str, dict], set[str]]:
    """Rows of ``trials.jsonl`` that can be reused (key -> latest valid row), and the keys of
    ``trials`` whose latest row ran with other weights or physics (rows of other trials, e.g. of
    a protocol sharing the folder, are neither)."""
    fingerprints = {
        c: policy_fingerprint(c)
        for c in sorted({t.controller for t in trials})
        if c not in BUILTIN_CONTROLLERS
    }
    done: dict[str, dict] = {}
    stale: set[str] = set()
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
            key = row["key"]
        except (json.JSONDecodeError, KeyError, TypeError):
            continue  # a line cut by an interruption
        if _still_valid(row, fingerprints):
            done[key] = row
            stale.discard(key)
        else:
            stale.add(key)
            done.pop(key, None)
    return done, stale & {t.key for t in trials}


def finished_rows(trials: list[Trial], out_dir: Path) -> list[dict]:
    """The rows of ``trials`` already in ``out_dir/trials.jsonl`` that ``--resume`` would keep,
    in trial order (none when the file is missing): what a partial report is made of."""
    path = Path(out_dir) / "trials.jsonl"
    done = _finished(path, trials)[0] if path.exists() else {}
    return [done[t.key] for t in trials if t.key in done]


def _kept_rows(path: Path, trials: list[Trial], resume: bool) -> dict[str, dict]:
    """With ``resume``, the rows of ``trials.jsonl`` at ``path`` that ``trials`` may keep (by
    key; stale weights or physics run again, :func:`_finished`); without, none, and the file
    is removed."""
    if resume and path.exists():
        done, stale = _finished(path, trials)
        if stale:
            print(
                f"resume: {len(stale)} finished trial(s) ran with other weights or physics;"
                " running them again"
            )
        return done
    if path.exists():
        path.unlink()
    return {}


def run_trials(
    trials: list[Trial],
    out_dir: Path,
    workers: int,
    resume: bool = False,
    backend: str = "local",
    address: str | None = None,
    stats: dict | None = None,
    rosbag: bool = False,
) -> list[dict]:
    """Run ``trials`` (skipping those already in ``trials.jsonl`` with ``resume``); rows in trial order.

    ``rosbag``: each recorded trial also writes its episode as a rosbag2 folder beside its
    ``.npz`` (:func:`rosbag_name`; a trial run again replaces its folder).

    ``stats``, if given, receives ``ran`` and ``reused``: how many trials ran now and how many
    were kept from ``trials.jsonl``.

    With ``resume``, a finished learned trial is run again when its policy file's SHA-256 differs
    from the one recorded in its row (or the row records none), and any finished trial when its
    row's ``physics`` signature (:func:`~bulletform.sim.world.physics_signature`) is not today's.

    ``backend``: ``"local"`` (``workers`` processes) or ``"ray"`` (Ray tasks; ``address`` of a
    running cluster, or None for a local Ray with ``workers`` CPUs).
    """
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    out_dir.mkdir(parents=True, exist_ok=True)
    records = out_dir / "records"
    records.mkdir(exist_ok=True)
    path = out_dir / "trials.jsonl"
    done = _kept_rows(path, trials, resume)
    # longest first (robots x duration, LIDAR on), so no worker idles on one long trial at the end;
    # results do not depend on the order (per-trial seeds)
    todo = sorted(
        (t for t in trials if t.key not in done),
        key=lambda t: -((t.num_robots or 7) ** 1.5) * t.duration_s * (t.controller != "expert"),
    )
    if rosbag:
        todo = [
            replace(t, rosbag=str((records / rosbag_name(t)).resolve())) if t.record else t
            for t in todo
        ]
    if stats is not None:
        stats.update(ran=len(todo), reused=len(trials) - len(todo))
    results = (
        _ray_results(todo, workers, address) if backend == "ray" else _local_results(todo, workers)
    )
    with (
        open(path, "a") as fh,
        tqdm(total=len(trials), initial=len(trials) - len(todo), desc="trials") as bar,
    ):
        for row, rec, frames in results:
            row = _save_record(row, rec, records)
            if frames is not None:
                from bulletform.evaluation.report import write_gif

                write_gif(frames, out_dir / "episode.gif", ANIMATION_EVERY * DT_S)
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            done[row["key"]] = row
            bar.update(1)
    return [done[t.key] for t in trials]
