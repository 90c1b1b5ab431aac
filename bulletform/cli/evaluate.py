"""``python -m bulletform.evaluate``: evaluate the expert and learned policies, write a paper-style report.

Protocol runs::

    python -m bulletform.evaluate --config evaluate/default.toml --out reports/default
    python -m bulletform.evaluate --config evaluate/paper.toml --out reports/paper --resume

One-off runs (no config)::

    python -m bulletform.evaluate --controller expert --task triangulation --num-robots 5 --trials 100 --duration 60
    python -m bulletform.evaluate --policy runs/x/policy.pt --task triangulation --num-robots 9 --trials 20
    python -m bulletform.evaluate --policy triangulation --num-robots 9 --trials 10 --handover 20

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
from pathlib import Path

import numpy as np

from bulletform.constants import TRIANGULATION_EXPERTS


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m bulletform.evaluate",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--config", help="protocol TOML under evaluate/ (Table 2, scalability, shapes)")
    ap.add_argument(
        "--out", help="output folder for results.json, summary.md, figures (default reports/<name>)"
    )
    ap.add_argument(
        "--controller",
        choices=["expert", "learned", "modular"],
        default=None,
        help="one-off run: which controller (modular: each robot detects the others in its own "
        "map and applies eq. (7) to the estimates, bulletform.modular; no communication)",
    )
    ap.add_argument(
        "--expert",
        choices=list(TRIANGULATION_EXPERTS),
        default="paper",
        help="one-off expert run, triangulation: the teacher (paper = eq. (7); lattice = eq. (7) "
        "plus a pull towards a fitted triangular lattice, the env's default expert_action; "
        "switched = eq. (7) up to 9 robots, lattice above)",
    )
    ap.add_argument(
        "--policy", default=None, help="shipped policy name or checkpoint path (implies learned)"
    )
    ap.add_argument("--task", default="triangulation", choices=["triangulation", "line", "circle"])
    ap.add_argument("--num-robots", type=int, default=None, help="team size (triangulation)")
    ap.add_argument(
        "--trials", type=int, default=None, help="random starts (one-off run or protocol override)"
    )
    ap.add_argument("--duration", type=float, default=None, help="seconds per trial")
    ap.add_argument(
        "--workers", type=int, default=os.cpu_count() or 1, help="worker processes (default: CPUs)"
    )
    ap.add_argument(
        "--seed", type=int, default=1000, help="base seed; trial i uses a seed derived from it"
    )
    ap.add_argument(
        "--resume",
        action="store_true",
        help="keep finished trials in --out and run the rest "
        "(learned trials whose weights file changed run again)",
    )
    ap.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="local worker processes, or one Ray task per trial (pip install 'bulletform[ray]')",
    )
    ap.add_argument(
        "--address",
        default=None,
        help="Ray cluster address HOST:PORT (default: start a local Ray with --workers CPUs); "
        "policies must be shipped names or paths every node can read",
    )
    ap.add_argument(
        "--handover",
        type=float,
        default=0.0,
        metavar="S",
        help="one-off learned run: the expert drives the first S seconds, then the policy "
        "(does it hold the expert's formation?)",
    )
    ap.add_argument(
        "--forward-deadband",
        type=float,
        default=None,
        metavar="F",
        help="one-off learned run: each robot zeroes its forward command when it is below F of "
        "full wheel speed (an output stage after the network; default 0 = off)",
    )
    ap.add_argument(
        "--impairments",
        metavar="JSON",
        help='one-off run: env faults as JSON, e.g. \'{"packet_loss": 0.3, '
        '"message_latency_steps": 5}\' (fields: bulletform.impairments.Impairments)',
    )
    ap.add_argument(
        "--no-figures",
        action="store_true",
        help="skip PNG/GIF figures; a protocol's animated trial then runs without recording, "
        "so its episode.gif is neither written nor overwritten",
    )
    ap.add_argument(
        "--report-only",
        action="store_true",
        help="with --config: run nothing, write summary.md, results.json and figures from the "
        "trials already finished in --out (those --resume would keep), e.g. after an interruption",
    )
    return ap


def one_off(args, argv: list[str] | None = None) -> int:
    from bulletform.evaluation.protocol import Trial, check_policies, run_trials
    from bulletform.evaluation.report import circle_centre_lines, cpu_listing

    trials_n = 10 if args.trials is None else args.trials
    duration = 60.0 if args.duration is None else args.duration
    ctrl = (
        "expert"
        if args.controller == "expert" or (args.controller is None and args.policy is None)
        else "modular"
        if args.controller == "modular"
        else (args.policy or args.task)
    )
    if ctrl == "modular" and (args.policy or args.task != "triangulation"):
        raise ValueError("--controller modular runs the triangulation and takes no --policy")
    if args.expert != "paper" and (ctrl != "expert" or args.task != "triangulation"):
        raise ValueError("--expert picks the teacher of a triangulation expert run")
    if args.handover and (ctrl == "expert" or args.handover >= duration):
        raise ValueError("--handover needs a learned policy and must be shorter than --duration")
    if args.forward_deadband:
        from bulletform.policy.checkpoint import check_deadband

        if ctrl == "expert":
            raise ValueError("--forward-deadband needs a learned policy")
        check_deadband(args.forward_deadband)
    impairments = ""
    if args.impairments:
        from bulletform.impairments import Impairments

        try:
            given = json.loads(args.impairments)
        except json.JSONDecodeError as exc:
            raise ValueError(f"--impairments is not JSON ({exc})") from None
        n = args.num_robots if args.task == "triangulation" else 7
        imp = Impairments.from_any(given, num_robots=n or 5, duration_s=duration)
        impairments = json.dumps(imp.changed(), sort_keys=True) if imp.active else ""
    trials = [
        Trial(
            "oneoff",
            args.task,
            ctrl,
            args.num_robots,
            args.seed + s,
            duration,
            handover_s=args.handover,
            forward_deadband=args.forward_deadband or 0.0,
            expert=args.expert if ctrl == "expert" else "paper",
            impairments=impairments,
        )
        for s in range(trials_n)
    ]
    check_policies(trials)
    out = Path(
        args.out
        or f"reports/oneoff-{args.task}-{ctrl if ctrl in ('expert', 'modular') else 'learned'}"
    )
    t0 = time.time()
    stats: dict = {}
    rows = run_trials(
        trials, out, args.workers, args.resume, args.backend, args.address, stats=stats
    )
    wall = time.time() - t0
    ge = 100 * np.array([r["group_error"] for r in rows])
    lines = []

    def med(key):
        v = [r[key] for r in rows if r[key] is not None]
        return (
            f"{np.median(v):.2f} s [IQR {np.percentile(v, 25):.2f}-{np.percentile(v, 75):.2f}] ({len(v)}/{len(rows)} defined)"
            if v
            else "never"
        )

    lines.append(
        f"{args.task}, {ctrl if ctrl != 'expert' else f'expert ({args.expert})'}, "
        f"N = {rows[0]['num_robots']}, {len(rows)} trials of {duration:.0f} s"
        + (f", impairments {impairments}" if impairments else "")
    )
    lines.append(f"  success@5%  = {100 * np.mean([r['success_5'] for r in rows]):.1f} %")
    lines.append(f"  success@10% = {100 * np.mean([r['success_10'] for r in rows]):.1f} %")
    lines.append(
        f"  Ē_g/d*      = median {np.median(ge):.2f} % [IQR {np.percentile(ge, 25):.2f}-{np.percentile(ge, 75):.2f}], "
        f"mean {ge.mean():.2f} ± {ge.std(ddof=1) if len(ge) > 1 else 0:.2f} %"
    )
    if args.handover:
        he = 100 * np.array([r["handover_error"] for r in rows])
        lines.append(
            f"  E_g/d* at the hand-over ({args.handover:g} s) = median {np.median(he):.2f} %, max {he.max():.2f} %"
        )
    lines.append(f"  T_converge(5%) = {med('t_converge_5')}")
    lines.append(f"  T_settle(5%)   = {med('t_settle_5')}")
    for line in circle_centre_lines(rows):
        lines.append(f"  {line}")
    print("\n".join(lines))
    (out / "results.json").write_text(json.dumps(rows, indent=1))
    command = " ".join(
        ["python -m bulletform.evaluate", *map(shlex.quote, sys.argv[1:] if argv is None else argv)]
    )
    (out / "summary.md").write_text(
        f"# One-off evaluation\n\n`{command}`\n\n{len(rows)} trials (seeds {trials[0].seed}–"
        f"{trials[-1].seed}): {stats['ran']} run in {wall / 60:.1f} min on {args.workers} "
        f"workers, {stats['reused']} kept from an earlier run (--resume); CPU: {cpu_listing(rows)}."
        "\n\n```\n"
        + "\n".join(lines)
        + "\n```\n\nPer-start rows: `trials.jsonl`; compare folders with `python -m bulletform.compare`.\n"
    )
    print(f"\nwrote {out}/summary.md, results.json ({wall:.0f} s)")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.workers < 1:
        print("error: --workers must be >= 1", file=sys.stderr)
        return 2
    if args.trials is not None and args.trials < 1:
        print("error: --trials must be >= 1", file=sys.stderr)
        return 2
    if args.duration is not None and args.duration <= 0:
        print("error: --duration must be positive", file=sys.stderr)
        return 2
    if args.handover < 0 or (args.handover and args.config):
        print(
            "error: --handover takes seconds >= 0, for a one-off run (no --config)", file=sys.stderr
        )
        return 2
    if args.report_only and not args.config:
        print("error: --report-only needs --config", file=sys.stderr)
        return 2
    if args.forward_deadband and args.config:
        print("error: --forward-deadband is for a one-off run (no --config)", file=sys.stderr)
        return 2
    if args.expert != "paper" and args.config:
        print("error: --expert is for a one-off run (no --config)", file=sys.stderr)
        return 2
    if args.impairments and args.config:
        print("error: --impairments is for a one-off run (no --config)", file=sys.stderr)
        return 2
    try:
        if args.config is None:
            return one_off(args, argv)
        from bulletform.evaluation.protocol import (
            build_trials,
            check_policies,
            finished_rows,
            load_protocol,
            run_trials,
        )
        from bulletform.evaluation.report import write_figures as write_paper_figures
        from bulletform.evaluation.report import write_summary as write_paper_summary
        from bulletform.evaluation.robustness import (
            build_robustness_trials,
            write_robustness_figure,
            write_robustness_summary,
        )
        from bulletform.evaluation.scale import (
            build_scale_trials,
            write_scale_figure,
            write_scale_summary,
        )

        cfg = load_protocol(args.config)
        kind = cfg.get("kind")
        scale = kind == "scale"
        if kind == "robustness":
            if args.trials is not None:
                cfg["trials"] = args.trials
            if args.duration is not None:
                cfg["duration_s"] = args.duration
            trials = build_robustness_trials(cfg)
        elif scale:
            for block in cfg.get("blocks", []):
                if args.trials is not None:
                    block["trials"] = args.trials
                if args.duration is not None:
                    block["duration_s"] = args.duration
            if args.no_figures:
                cfg.pop("animation_n", None)
            trials = build_scale_trials(cfg)
        else:
            if args.trials is not None:
                cfg.update(
                    trials=args.trials, scalability_trials=args.trials, shape_trials=args.trials
                )
            if args.duration is not None:
                cfg["duration_s"] = args.duration
            if args.no_figures:
                cfg["animation"] = False
            trials = build_trials(cfg)
        check_policies(trials)

        def write_summary(rows, out, header):  # the protocol's own report
            if kind == "robustness":
                return write_robustness_summary(rows, out, header, cfg)
            if not scale:
                return write_paper_summary(rows, out, header)
            return write_scale_summary(rows, out, header)

        def write_figures(rows, out):
            if kind == "robustness":
                return write_robustness_figure(rows, out, cfg)
            return write_scale_figure(rows, out) if scale else write_paper_figures(rows, out)
    except (ValueError, FileNotFoundError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out or f"reports/{Path(args.config).stem}")
    if args.report_only:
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
        print(
            f"wrote {out}/summary.md, results.json, figures from {len(rows)} of {len(trials)} trials"
        )
        return 0
    t0 = time.time()
    stats: dict = {}
    rows = run_trials(
        trials, out, args.workers, args.resume, args.backend, args.address, stats=stats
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


if __name__ == "__main__":
    sys.exit(main())
