"""``python -m bulletform evaluate``: evaluate the expert and learned policies, write a paper-style report.

Protocol runs::

    python -m bulletform evaluate --config evaluate/default.toml --out reports/default
    python -m bulletform evaluate --config evaluate/paper.toml --out reports/paper --resume

One-off runs (no config)::

    python -m bulletform evaluate --controller expert --task triangulation --num-robots 5 --trials 100 --duration 60
    python -m bulletform evaluate --policy runs/x/policy.pt --task triangulation --num-robots 9 --trials 20
    python -m bulletform evaluate --policy triangulation --num-robots 9 --trials 10 --handover 20

``--handover S`` is a hold test: the expert drives the first S seconds (it converges in about 4),
then the learned policy must keep the formation it is handed; Ē_g/d* and success read as usual.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bulletform.constants import TRIANGULATION_EXPERTS
from bulletform.tasks import task_class


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m bulletform evaluate",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _what_runs(ap.add_argument_group("what runs"))
    _how_it_drives(ap.add_argument_group("one-off learned runs"))
    _how_it_runs(ap.add_argument_group("how it runs"))
    return ap


def _what_runs(g) -> None:
    """The protocol or one-off run's controller, team, starts and faults."""
    g.add_argument("--config", help="protocol TOML under evaluate/ (Table 2, scalability, shapes)")
    g.add_argument(
        "--out", help="output folder for results.json, summary.md, figures (default reports/<name>)"
    )
    g.add_argument(
        "--controller",
        choices=["expert", "learned", "modular", "modular-fixed"],
        default=None,
        help="one-off run: which controller (modular: each robot detects the others in its own "
        "map and applies eq. (7) to the estimates, bulletform.modular; no communication; "
        "modular-fixed: the same with the former fixed 0.12 m centre offset instead of the "
        "range-dependent one)",
    )
    g.add_argument(
        "--expert",
        choices=list(TRIANGULATION_EXPERTS),
        default="paper",
        help="one-off expert run, triangulation: the teacher (paper = eq. (7); lattice = eq. (7) "
        "plus a pull towards a fitted triangular lattice, the env's default expert_action; "
        "switched = eq. (7) up to 9 robots, lattice above)",
    )
    g.add_argument(
        "--policy", default=None, help="shipped policy name or checkpoint path (implies learned)"
    )
    g.add_argument("--task", default="triangulation", choices=["triangulation", "line", "circle"])
    g.add_argument("--num-robots", type=int, default=None, help="team size (triangulation)")
    g.add_argument(
        "--trials", type=int, default=None, help="random starts (one-off run or protocol override)"
    )
    g.add_argument("--duration", type=float, default=None, help="seconds per trial")
    g.add_argument(
        "--seed",
        type=int,
        default=1000,
        help="one-off run: trial s (0, 1, ...) runs seed SEED + s (default 1000); protocols seed "
        "trial s of N robots base_seed + 100 N + s, so --seed 1900 replays reports/extended's "
        "N = 9 starts (docs/evaluation.md)",
    )
    g.add_argument(
        "--impairments",
        metavar="JSON",
        help='one-off run: env faults as JSON, e.g. \'{"packet_loss": 0.3, '
        '"message_latency_steps": 5}\' (fields: bulletform.impairments.Impairments)',
    )


def _how_it_drives(g) -> None:
    """A learned run's hold test and output stage."""
    g.add_argument(
        "--handover",
        type=float,
        default=0.0,
        metavar="S",
        help="one-off learned run: the expert drives the first S seconds, then the policy "
        "(does it hold the expert's formation?)",
    )
    g.add_argument(
        "--forward-deadband",
        type=float,
        default=None,
        metavar="F",
        help="one-off learned run: each robot zeroes its forward command when it is below F of "
        "full wheel speed (an output stage after the network; default 0 = off)",
    )
    g.add_argument(
        "--action-smoothing",
        type=float,
        default=None,
        metavar="A",
        help="one-off learned run: each robot low-passes its own commands, u_t = A u_(t-1) + "
        "(1 - A) pi_t, an output stage after the network (default 0 = off)",
    )


def _how_it_runs(g) -> None:
    """Where trials run, what is kept, what is written."""
    g.add_argument(
        "--workers", type=int, default=os.cpu_count() or 1, help="worker processes (default: CPUs)"
    )
    g.add_argument(
        "--resume",
        action="store_true",
        help="keep finished trials in --out and run the rest "
        "(learned trials whose weights file changed run again)",
    )
    g.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="local worker processes, or one Ray task per trial (pip install 'bulletform[ray]')",
    )
    g.add_argument(
        "--address",
        default=None,
        help="Ray cluster address HOST:PORT (default: start a local Ray with --workers CPUs); "
        "policies must be shipped names or paths every node can read",
    )
    g.add_argument(
        "--no-figures",
        action="store_true",
        help="skip PNG/GIF figures; a protocol's animated trial then runs without recording, "
        "so its episode.gif is neither written nor overwritten",
    )
    g.add_argument(
        "--rosbag",
        action="store_true",
        help="also write each recorded trial (a one-off run: its first) as a rosbag2 folder "
        "(MCAP) beside its .npz in OUT/records/, for Foxglove, RViz or ros2 bag play "
        "(docs/recording.md; pip install 'bulletform[ros]')",
    )
    g.add_argument(
        "--report-only",
        action="store_true",
        help="with --config: run nothing, write summary.md, results.json and figures from the "
        "trials already finished in --out (those --resume would keep), e.g. after an interruption",
    )


def one_off(args, argv: list[str] | None = None) -> int:
    from bulletform.evaluation.protocol import check_policies, run_trials
    from bulletform.evaluation.report import cpu_listing

    trials = one_off_trials(args)
    check_policies(trials)
    ctrl, duration, impairments = trials[0].controller, trials[0].duration_s, trials[0].impairments
    kind = ctrl if ctrl in ("expert", "modular", "modular-fixed") else "learned"
    out = Path(args.out or f"reports/oneoff-{args.task}-{kind}")
    t0 = time.time()
    stats: dict = {}
    if args.rosbag:  # a one-off run records its first trial
        trials[0] = replace(trials[0], record=True)
    rows = run_trials(
        trials, out, args.workers, args.resume, args.backend, args.address, stats, args.rosbag
    )
    wall = time.time() - t0
    lines = one_off_lines(args, rows, ctrl, duration, impairments)
    print("\n".join(lines))
    (out / "results.json").write_text(json.dumps(rows, indent=1))
    command = " ".join(
        ["python -m bulletform evaluate", *map(shlex.quote, sys.argv[1:] if argv is None else argv)]
    )
    (out / "summary.md").write_text(
        f"# One-off evaluation\n\n`{command}`\n\n{len(rows)} trials (seeds {trials[0].seed}–"
        f"{trials[-1].seed}): {stats['ran']} run in {wall / 60:.1f} min on {args.workers} "
        f"workers, {stats['reused']} kept from an earlier run (--resume); CPU: {cpu_listing(rows)}."
        "\n\n```\n"
        + "\n".join(lines)
        + "\n```\n\nPer-start rows: `trials.jsonl`; compare folders with `python -m bulletform compare`.\n"
    )
    print(f"\nwrote {out}/summary.md, results.json ({wall:.0f} s)")
    return 0


def one_off_trials(args) -> list:
    """The one-off run's trials; ``ValueError`` naming a flag that does not fit the controller."""
    from bulletform.evaluation.protocol import Trial

    duration = 60.0 if args.duration is None else args.duration
    ctrl = (
        "expert"
        if args.controller == "expert" or (args.controller is None and args.policy is None)
        else args.controller
        if args.controller in ("modular", "modular-fixed")
        else (args.policy or args.task)
    )
    if ctrl.startswith("modular") and (args.policy or not task_class(args.task).modular_baseline):
        raise ValueError(f"--controller {ctrl} runs the triangulation and takes no --policy")
    if args.expert != "paper" and (
        ctrl != "expert" or args.expert not in task_class(args.task).teachers
    ):
        raise ValueError("--expert picks the teacher of a triangulation expert run")
    if args.handover and (ctrl == "expert" or args.handover >= duration):
        raise ValueError("--handover needs a learned policy and must be shorter than --duration")
    from bulletform.policy.runtime import check_deadband, check_smoothing

    for value, flag, check in (  # the policy's output stages
        (args.forward_deadband, "--forward-deadband", check_deadband),
        (args.action_smoothing, "--action-smoothing", check_smoothing),
    ):
        if value:
            if ctrl == "expert":
                raise ValueError(f"{flag} needs a learned policy")
            check(value)
    impairments = ""
    if args.impairments:
        from bulletform.impairments import Impairments

        try:
            given = json.loads(args.impairments)
        except json.JSONDecodeError as exc:
            raise ValueError(f"--impairments is not JSON ({exc})") from None
        n = task_class(args.task).team_size or args.num_robots
        imp = Impairments.from_any(given, num_robots=n or 5, duration_s=duration)
        impairments = json.dumps(imp.changed(), sort_keys=True) if imp.active else ""
    return [
        Trial(
            "oneoff",
            args.task,
            ctrl,
            args.num_robots,
            args.seed + s,
            duration,
            handover_s=args.handover,
            forward_deadband=args.forward_deadband or 0.0,
            action_smoothing=args.action_smoothing or 0.0,
            expert=args.expert if ctrl == "expert" else "paper",
            impairments=impairments,
        )
        for s in range(10 if args.trials is None else args.trials)
    ]


def one_off_lines(args, rows: list[dict], ctrl: str, duration: float, impairments: str):
    """The one-off run's printed summary: success, Ē_g/d*, hand-over error, T_converge."""
    from bulletform.evaluation.report import circle_centre_lines

    ge = 100 * np.array([r["group_error"] for r in rows])

    def med(key):
        v = [r[key] for r in rows if r[key] is not None]
        return (
            f"{np.median(v):.2f} s [IQR {np.percentile(v, 25):.2f}-{np.percentile(v, 75):.2f}] ({len(v)}/{len(rows)} defined)"
            if v
            else "never"
        )

    lines = [
        f"{args.task}, {ctrl if ctrl != 'expert' else f'expert ({args.expert})'}, "
        f"N = {rows[0]['num_robots']}, {len(rows)} trials of {duration:.0f} s"
        + (f", impairments {impairments}" if impairments else ""),
        f"  success@5%  = {100 * np.mean([r['success_5'] for r in rows]):.1f} %",
        f"  success@10% = {100 * np.mean([r['success_10'] for r in rows]):.1f} %",
        f"  Ē_g/d*      = median {np.median(ge):.2f} % [IQR {np.percentile(ge, 25):.2f}-{np.percentile(ge, 75):.2f}], "
        f"mean {ge.mean():.2f} ± {ge.std(ddof=1) if len(ge) > 1 else 0:.2f} %",
    ]
    if args.handover:
        he = 100 * np.array([r["handover_error"] for r in rows])
        lines.append(
            f"  E_g/d* at the hand-over ({args.handover:g} s) = median {np.median(he):.2f} %, max {he.max():.2f} %"
        )
    lines.append(f"  T_converge(5%) = {med('t_converge_5')}")
    lines.append(f"  T_settle(5%)   = {med('t_settle_5')}")
    lines += [f"  {line}" for line in circle_centre_lines(rows)]
    return lines


def bad_arguments(args) -> str | None:
    """What is wrong with the command line, before anything runs (``None``: nothing)."""
    one_off_only = (
        (args.forward_deadband, "--forward-deadband"),
        (args.action_smoothing, "--action-smoothing"),
        (args.expert != "paper", "--expert"),
        (args.impairments, "--impairments"),
    )
    checks = [
        (args.workers < 1, "--workers must be >= 1"),
        (args.trials is not None and args.trials < 1, "--trials must be >= 1"),
        (args.duration is not None and args.duration <= 0, "--duration must be positive"),
        (
            args.handover < 0 or bool(args.handover and args.config),
            "--handover takes seconds >= 0, for a one-off run (no --config)",
        ),
        (args.report_only and not args.config, "--report-only needs --config"),
    ]
    checks += [
        (bool(given and args.config), f"{flag} is for a one-off run (no --config)")
        for given, flag in one_off_only
    ]
    return next((why for bad, why in checks if bad), None)


def protocol_trials(args):
    """The protocol's trials (with the command line's overrides) and its report writers
    ``(write_summary(rows, out, header), write_figures(rows, out))``."""
    from bulletform.evaluation import report, robustness, scale
    from bulletform.evaluation.protocol import build_trials, check_policies, load_protocol

    cfg = load_protocol(args.config)
    kind = cfg.get("kind")
    if kind == "robustness":
        cfg.update({k: v for k, v in _overrides(args).items() if v is not None})
        trials = robustness.build_robustness_trials(cfg)
        writers = (
            lambda rows, out, header: robustness.write_robustness_summary(rows, out, header, cfg),
            lambda rows, out: robustness.write_robustness_figure(rows, out, cfg),
        )
    elif kind == "scale":
        for block in cfg.get("blocks", []):
            block.update({k: v for k, v in _overrides(args).items() if v is not None})
        if args.no_figures:
            cfg.pop("animation_n", None)
        trials = scale.build_scale_trials(cfg)
        writers = (scale.write_scale_summary, scale.write_scale_figure)
    else:
        if args.trials is not None:
            cfg.update(trials=args.trials, scalability_trials=args.trials, shape_trials=args.trials)
        if args.duration is not None:
            cfg["duration_s"] = args.duration
        if args.no_figures:
            cfg["animation"] = False
        trials = build_trials(cfg)
        writers = (report.write_summary, report.write_figures)
    check_policies(trials)
    return trials, writers


def _overrides(args) -> dict:
    return {"trials": args.trials, "duration_s": args.duration}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    why = bad_arguments(args)
    if why:
        print(f"error: {why}", file=sys.stderr)
        return 2
    try:
        if args.config is None:
            return one_off(args, argv)
        trials, (write_summary, write_figures) = protocol_trials(args)
    except (ValueError, FileNotFoundError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out or f"reports/{Path(args.config).stem}")
    if args.report_only:
        return report_only(args, trials, out, write_summary, write_figures)
    from bulletform.evaluation.protocol import run_trials

    t0 = time.time()
    stats: dict = {}
    rows = run_trials(
        trials, out, args.workers, args.resume, args.backend, args.address, stats, args.rosbag
    )
    wall = time.time() - t0
    timing = f"{wall / 60:.1f} min on {args.workers} workers"
    header = f"`{args.config}`, {len(rows)} trials, {timing}"
    if stats["reused"]:
        header = (
            f"`{args.config}`, {len(rows)} trials: {stats['ran']} run in {timing}, "
            f"{stats['reused']} kept from an earlier run (--resume)"
        )
    text = write_summary(rows, out, header)
    if not args.no_figures:
        write_figures(rows, out)
    print(text)
    print(f"\nwrote {out}/summary.md, results.json, figures ({wall:.0f} s)")
    return 0


def report_only(args, trials, out: Path, write_summary, write_figures) -> int:
    """``--report-only``: the report from the trials already in ``out``."""
    from bulletform.evaluation.protocol import finished_rows

    rows = finished_rows(trials, out)
    if not rows:
        print(f"error: no finished trials of {args.config} in {out}", file=sys.stderr)
        return 2
    header = (
        f"`{args.config}`, {len(rows)} trials, all finished (--report-only)"
        if len(rows) == len(trials)
        else f"`{args.config}`, partial: {len(rows)} of {len(trials)} trials finished "
        "(--report-only; `--resume` runs the rest)"
    )
    write_summary(rows, out, header)
    if not args.no_figures:
        write_figures(rows, out)
    print(f"wrote {out}/summary.md, results.json, figures from {len(rows)} of {len(trials)} trials")
    return 0


if __name__ == "__main__":
    sys.exit(main())
