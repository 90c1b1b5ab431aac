"""Paper-style report: ``results.json``, ``summary.md`` (Table 2, Fig. 5/6 numbers, shapes) and PNG figures."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np

from bulletform.constants import D_STAR_M
from bulletform.metrics import ring_centre
from bulletform.tasks import Circle

PAPER: dict[str, dict] = {
    "expert_n5": {"group_error": 1.76, "t_converge": 12.9},
    "learned_n5": {"group_error": 3.12, "t_converge": 18.2},
    "line": {"ours": (1.8, 1.1), "agarwal": (7.4, 2.9)},
    "circle": {"ours": (3.4, 1.4), "agarwal": (4.2, 1.2)},
}


def _q(values):
    v = np.array([x for x in values if x is not None], dtype=float)
    if len(v) == 0:
        return None, None, None
    return tuple(float(x) for x in np.percentile(v, [50, 25, 75]))


def _fmt(x, scale=1.0, unit=""):
    return "—" if x is None else f"{x * scale:.2f}{unit}"


def _miqr(values, scale=1.0):
    m, lo, hi = _q(values)
    if m is None:
        return "—"
    return f"{m * scale:.2f} [{lo * scale:.2f}, {hi * scale:.2f}]"


def _rows(results, group, controller_is_expert, task="triangulation", n=None):
    return [
        r
        for r in results
        if r["group"] == group
        and r["task"] == task
        and (r["controller"] == "expert") == controller_is_expert
        and (n is None or r["num_robots"] == n)
    ]


def trained_with(results: list[dict], groups=("table2", "scalability")) -> str:
    """``"trained with N = 5"`` (or ``"N = 4–20"``, or each network's where they differ) from the
    weights metadata of the learned triangulation controllers of ``groups``; ``"learned"``
    where a weights file cannot be read."""
    from bulletform.policy.checkpoint import read_checkpoint, resolve

    labels = []
    names = sorted(
        {r["controller"] for r in results if r["group"] in groups and r["controller"] != "expert"}
    )
    for name in names:
        try:
            sizes = read_checkpoint(resolve(name)).get("metadata", {}).get("trained_num_robots")
        except (FileNotFoundError, ValueError, OSError):
            sizes = None
        if sizes and not isinstance(sizes, int):
            sizes = sorted(set(sizes))  # a draw list repeats sizes to weight them
        if isinstance(sizes, int):
            label = f"N = {sizes}"
        elif sizes and sizes == list(range(sizes[0], sizes[-1] + 1)):
            label = f"N = {sizes[0]}–{sizes[-1]}"
        elif sizes:
            label = "N = " + ", ".join(str(n) for n in sizes)
        else:
            return "learned"
        if label not in labels:
            labels.append(label)
    return f"trained with {' / '.join(labels)}" if labels else "learned"


def circle_centre_lines(results: list[dict]) -> list[str]:
    """Lines saying, per controller, around which robot the final circle formed (circle rows with
    positions, any group)."""
    out = []
    for expert in (False, True):
        rows = [
            r
            for r in results
            if r["task"] == Circle.name
            and (r["controller"] == "expert") == expert
            and "final_positions" in r
        ]
        if not rows:
            continue
        lm = [
            ring_centre(r["final_positions"], D_STAR_M) == len(r["final_positions"]) - 1
            for r in rows
        ]
        err = 100 * np.array([r["group_error"] for r in rows])
        on, off = err[np.array(lm)], err[~np.array(lm)]
        mean = lambda e: f" (mean Ē_g/d* {e.mean():.2f} %)" if len(e) else ""  # noqa: E731
        out.append(
            f"Circle, {'expert' if expert else 'learned'}: the final ring is centred on the landmark "
            f"in {len(on)} of {len(rows)} starts{mean(on)} and on a mobile robot in "
            f"{len(off)}{mean(off)}; "
            "ring centre = the robot the others lie closest to d* from (`metrics.ring_centre`)."
        )
    return out + ([""] if out else [])


def _share(rows: list[dict], mask: np.ndarray) -> str:
    """``k of n starts (mean Ē_g/d* x %, success 10 % s / k)`` for the rows where ``mask``."""
    picked = [r for r, m in zip(rows, mask, strict=True) if m]
    text = f"{len(picked)} of {len(rows)} starts"
    if picked:
        err = 100 * np.mean([r["group_error"] for r in picked])
        ok = sum(bool(r["success_10"]) for r in picked)
        text += f" (mean Ē_g/d* {err:.2f} %, success 10 % {ok} / {len(picked)})"
    return text


def landmark_view_lines(results: list[dict], lost_below: float = 0.5) -> list[str]:
    """Per shape task and controller: in how many starts some landmark was in view (in some
    mobile robot's map square) for less than ``lost_below`` of the steps, and the mean Ē_g/d* of
    those starts and of the others. Rows from before ``landmark_in_view`` existed are left out."""
    out = []
    for task in ("line", "circle"):
        for expert in (False, True):
            rows = [r for r in _rows(results, "shapes", expert, task) if "landmark_in_view" in r]
            if not rows:
                continue
            lost = np.array([min(r["landmark_in_view"]) < lost_below for r in rows])
            err = 100 * np.array([r["group_error"] for r in rows])
            mean = lambda e: f" (mean Ē_g/d* {e.mean():.2f} %)" if len(e) else ""  # noqa: E731
            out.append(
                f"{task.capitalize()}, {'expert' if expert else 'learned'}: a landmark was outside "
                f"every mobile robot's map for more than {100 * (1 - lost_below):.0f} % of the steps "
                f"in {lost.sum()} of {len(rows)} starts{mean(err[lost])}; the other "
                f"{(~lost).sum()}{mean(err[~lost])}; per-trial field `landmark_in_view`."
            )
            rows = [r for r in rows if "landmark_in_view_at_start" in r]
            if rows:
                hidden = np.array([not all(r["landmark_in_view_at_start"]) for r in rows])
                out.append(
                    f"{task.capitalize()}, {'expert' if expert else 'learned'}: some landmark was in "
                    f"no mobile robot's map at t = 0 in {_share(rows, hidden)}; in every landmark's "
                    f"view at t = 0: {_share(rows, ~hidden)}; per-trial field "
                    "`landmark_in_view_at_start`."
                )
    return out + ([""] if out else [])


def cpu_listing(rows: list[dict]) -> str:
    """``"AMD EPYC / AVX2 (20), ..."``: trials per CPU model / vector instruction set."""
    cpus = Counter(
        r.get("cpu", "not recorded") + (f" / {r['cpu_isa']}" if r.get("cpu_isa") else "")
        for r in rows
    )
    return ", ".join(f"{c} ({n})" for c, n in sorted(cpus.items()))


def write_summary(results: list[dict], out_dir: Path, header: str) -> str:
    """``summary.md`` of the paper's protocol: provenance, Table 2 and Fig. 5, Fig. 6, the rows
    beyond the paper's sizes, the other shapes (Fig. 7); ``results.json`` beside it."""
    lines = _provenance_lines(results, header)
    for section in (_table2_lines, _fig6_lines, _scalability_lines, _shapes_lines):
        lines += section(results)
    return save_report(out_dir, lines, results)


def _provenance_lines(results: list[dict], header: str) -> list[str]:
    """The header: metrics, weights, CPUs and physics of the trials."""
    lines = [
        f"# bulletform evaluation — {header}",
        "",
        "Metrics as defined in docs/design.md: Ē_g/d* = mean of E_g/d* over the last 20 s; success(τ) = the 20 s "
        "trailing mean stays below τ from some t_c to the end; T_converge = that smallest t_c; T_settle = "
        "classic settling time of the instantaneous error. Medians with [25th, 75th] percentiles.",
        "",
    ]
    weights = sorted(
        {(r["controller"], r["policy_sha256"]) for r in results if r.get("policy_sha256")}
    )
    if weights:
        listed = ", ".join(f"{c} `{h[:12]}`" for c, h in weights)
        lines += [f"Policies (SHA-256 of the weights file, first 12 hex digits): {listed}.", ""]
    lines += [
        "Trials per CPU model / vector instruction set (learned trials are not bit-identical across"
        f" them): {cpu_listing(results)}.",
        "",
    ]
    physics = Counter(
        r.get("physics", "not recorded (before commit a9d10bd, 2026-12-17)") for r in results
    )
    listed = ", ".join(f"{c} ({n})" for c, n in sorted(physics.items()))
    lines += [f"Trials per physics (settings, URDFs' SHA-256): {listed}.", ""]
    return lines


def _table2_lines(results: list[dict]) -> list[str]:
    """Table 2 and Fig. 5: the learned policy's and the expert's rows per N."""
    lines = []
    sizes = sorted({r["num_robots"] for r in results if r["group"] == "table2"})
    trained = trained_with(results, ("table2",))
    for expert in (False, True):
        name = "expert" if expert else f"learned policy ({trained})"
        lines += [
            f"## Table 2 and Fig. 5 — {name}",
            "",
            "| N | trials | success 5 % | success 10 % | Ē_g/d* % | T_converge(5 %) s | T_settle(5 %) s |",
            "|---|---|---|---|---|---|---|",
        ]
        for n in sizes:
            rows = _rows(results, "table2", expert, n=n)
            if not rows:
                continue
            s5 = 100 * np.mean([r["success_5"] for r in rows])
            s10 = 100 * np.mean([r["success_10"] for r in rows])
            lines.append(
                f"| {n} | {len(rows)} | {s5:.0f} % | {s10:.0f} % | {_miqr([r['group_error'] for r in rows], 100)} | "
                f"{_miqr([r['t_converge_5'] for r in rows])} | {_miqr([r['t_settle_5'] for r in rows])} |"
            )
        lines.append("")
    lines += [
        "Paper (learned, Table 2): success 100 % at 10 % tolerance for N = 4…9; median Ē_g/d* 2–6 %.",
        "",
    ]
    return lines


def _fig6_lines(results: list[dict]) -> list[str]:
    """Fig. 6: expert against learned at N = 5 (when both ran)."""
    lines = []
    e5, l5 = _rows(results, "table2", True, n=5), _rows(results, "table2", False, n=5)
    if e5 and l5:
        lines += [
            "## Fig. 6 — expert vs learned, N = 5",
            "",
            "| controller | median Ē_g/d* % | median T_converge(5 %) s | median T_settle(5 %) s | paper Ē_g/d* % | paper T_converge s |",
            "|---|---|---|---|---|---|",
        ]
        for label, rows, key in (("expert", e5, "expert_n5"), ("learned", l5, "learned_n5")):
            lines.append(
                f"| {label} | {_fmt(_q([r['group_error'] for r in rows])[0], 100)} | "
                f"{_fmt(_q([r['t_converge_5'] for r in rows])[0])} | {_fmt(_q([r['t_settle_5'] for r in rows])[0])} | "
                f"{PAPER[key]['group_error']} | {PAPER[key]['t_converge']} |"
            )
        lines += [
            "",
            "The paper's T_converge cannot be reproduced from its wording (docs/design.md); compare "
            "learned against expert within this table.",
            "",
        ]
    return lines


def _scalability_lines(results: list[dict]) -> list[str]:
    """The rows beyond the paper's sizes."""
    lines = []
    scal = [r for r in results if r["group"] == "scalability"]
    if scal:
        names = ", ".join(f"`{c}`" for c in sorted({r["controller"] for r in scal}))
        lines += [
            f"## Scalability beyond the paper (policy {names}, "
            f"{trained_with(results, ('scalability',))})",
            "",
            "| N | trials | success 10 % | median Ē_g/d* % |",
            "|---|---|---|---|",
        ]
        for n in sorted({r["num_robots"] for r in scal}):
            rows = [r for r in scal if r["num_robots"] == n]
            lines.append(
                f"| {n} | {len(rows)} | {100 * np.mean([r['success_10'] for r in rows]):.0f} % | "
                f"{_fmt(_q([r['group_error'] for r in rows])[0], 100)} |"
            )
        lines.append("")
    return lines


def _shapes_lines(results: list[dict]) -> list[str]:
    """Fig. 7: line and circle, learned and expert."""
    lines = []
    shapes = [r for r in results if r["group"] == "shapes"]
    if shapes:
        lines += [
            "## Other formation shapes (Fig. 7) — mean ± SD of Ē_g/d* %",
            "",
            "| task | learned (ours) | expert (ours) | paper | Agarwal et al. 2020 |",
            "|---|---|---|---|---|",
        ]
        for task in ("line", "circle"):
            cells = []
            for expert in (False, True):
                v = 100 * np.array(
                    [r["group_error"] for r in _rows(results, "shapes", expert, task)]
                )
                cells.append(
                    f"{v.mean():.2f} ± {v.std(ddof=1) if len(v) > 1 else 0:.2f} (n={len(v)})"
                    if len(v)
                    else "—"
                )
            p, a = PAPER[task]["ours"], PAPER[task]["agarwal"]
            lines.append(
                f"| {task} | {cells[0]} | {cells[1]} | {p[0]} ± {p[1]} | {a[0]} ± {a[1]} |"
            )
        lines.append("")
        lines += circle_centre_lines(results)
        lines += landmark_view_lines(results)
    return lines


def save_report(out_dir: str | Path, lines: list[str], results) -> str:
    """Write ``summary.md`` (``lines``) and ``results.json`` (``results``) into ``out_dir``;
    returns the summary's text."""
    text = "\n".join(lines)
    out_dir = Path(out_dir)
    (out_dir / "summary.md").write_text(text)
    (out_dir / "results.json").write_text(json.dumps(results, indent=1))
    return text


def _box_figure(groups: list[tuple[str, list[dict]]], xlabel: str, title: str, path: Path) -> str:
    """Box plots of Ē_g/d* (%) and T_converge(5 %) (s), one box per labelled group of trials."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, scale, label in (
        (axes[0], "group_error", 100.0, "Ē_g/d* (%)"),
        (axes[1], "t_converge_5", 1.0, "T_converge 5 % (s)"),
    ):
        data = [[r[key] * scale for r in rows if r[key] is not None] for _, rows in groups]
        ax.boxplot([v or [np.nan] for v in data], tick_labels=[g for g, _ in groups])
        ax.set_xlabel(xlabel)
        ax.set_ylabel(label)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name


def write_figures(results: list[dict], out_dir: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")

    made = []
    sizes = sorted({r["num_robots"] for r in results if r["group"] == "table2"})
    # Fig. 5: box plots by N (learned); Fig. 6: expert vs learned at N = 5
    by_n = [(str(n), _rows(results, "table2", False, n=n)) for n in sizes]
    made.append(
        _box_figure(
            by_n,
            "number of robots N",
            f"Learned policy ({trained_with(results, ('table2',))})",
            out_dir / "fig5_boxplots.png",
        )
    )
    e5, l5 = _rows(results, "table2", True, n=5), _rows(results, "table2", False, n=5)
    if e5 and l5:
        made.append(
            _box_figure(
                [("expert", e5), ("learned", l5)],
                "",
                "N = 5",
                out_dir / "fig6_expert_vs_learned.png",
            )
        )
    # Fig. 4 / 7: trajectories and inter-robot distances from the recorded episodes
    made += [_episode_figure(r, out_dir) for r in results if r.get("record")]
    return made


def _episode_figure(r: dict, out_dir: Path) -> str:
    """Fig. 4 / 7 of a recorded trial ``r``: its Gabriel-edge lengths over time beside its
    trajectories and final graph, as ``episode_<record>.png`` in ``out_dir``; returns the name."""
    import matplotlib.pyplot as plt

    from bulletform.recording import EpisodeRecord

    rec = EpisodeRecord.load(out_dir / "records" / r["record"])
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(11, 4.5))
    for i in range(rec.positions.shape[1]):
        a1.plot(rec.positions[:, i, 0], rec.positions[:, i, 1], lw=1)
        a1.plot(*rec.positions[::200, i].T, "^", ms=4)
    for i, j in rec.edges_at(len(rec.times) - 1):
        a1.plot(*rec.positions[-1, [i, j]].T, "k-", lw=1.5)
    a1.set_aspect("equal")
    a1.set_title("trajectories (markers every 10 s), final Gabriel graph")
    for k in range(0, len(rec.times), 4):
        e = rec.edges_at(k)
        d = np.linalg.norm(rec.positions[k, e[:, 0]] - rec.positions[k, e[:, 1]], axis=1)
        a0.plot(np.full(len(d), rec.times[k]), d, ",", color="tab:blue")
    a0.axhline(rec.d_star, color="k", ls="--", lw=1)
    a0.set_xlabel("t (s)")
    a0.set_ylabel("Gabriel-edge lengths d_ij (m)")
    a0.set_ylim(0, 6)
    ctrl = "expert" if r["controller"] == "expert" else "learned"
    fig.suptitle(
        f"{r['task']}, {ctrl}, N = {r['num_robots']}, Ē_g/d* = {100 * r['group_error']:.2f} %"
    )
    fig.tight_layout()
    name = f"episode_{Path(r['record']).stem}.png"
    fig.savefig(out_dir / name, dpi=90)
    plt.close(fig)
    return name


def write_gif(frames: np.ndarray, path: Path, frame_s: float) -> str:
    """Write ``uint8 (F, H, W, 3)`` frames (the env's ``rgb_array`` images) as a looping GIF."""
    import imageio.v2 as imageio

    imageio.mimsave(path, list(frames), duration=frame_s, loop=0)
    return path.name
