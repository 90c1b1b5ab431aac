"""The team-size protocol (``kind = "scale"``, ``evaluate/scale.toml``): every controller on the
same starts at every N of its size blocks; a table and a figure of Ē_g/d* and success against N.

Controllers are policy names or paths, ``"expert"`` / ``"expert:paper"`` (eq. (7)) and
``"expert:lattice"`` (the lattice teacher). Start seeds are ``base_seed + 100 N + s``, the Table 2
protocol's, so rows at N = 4…9 share their starts with ``reports/extended``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bulletform.evaluation.protocol import Trial
from bulletform.tasks import TRIANGULATION_EXPERTS

SCALE_KEYS = {"kind", "base_seed", "controllers", "blocks", "animation_n", "record_first"}
BLOCK_KEYS = {"sizes", "trials", "duration_s", "start"}
HOLD = "hold"  # the group of a block with start = "lattice": the team starts formed


def parse_controller(name: str) -> tuple[str, str]:
    """``(controller, expert)`` of a controller entry: ``"expert:lattice"`` → ``("expert", "lattice")``."""
    if name == "expert" or name.startswith("expert:"):
        teacher = name.partition(":")[2] or "paper"
        if teacher not in TRIANGULATION_EXPERTS:
            raise ValueError(
                f"controllers: {name!r} names no teacher; use expert:{'|'.join(TRIANGULATION_EXPERTS)}"
            )
        return "expert", teacher
    return name, "paper"


def label(row_or_trial) -> str:
    """How a controller reads in tables and legends: ``expert (lattice)``, or the policy name."""
    r = row_or_trial if isinstance(row_or_trial, dict) else vars(row_or_trial)
    return (
        f"expert ({r.get('expert') or 'paper'})" if r["controller"] == "expert" else r["controller"]
    )


def build_scale_trials(cfg: dict) -> list[Trial]:
    """The trials of a ``kind = "scale"`` protocol; bad keys, sizes or controllers raise
    ``ValueError`` naming them."""
    unknown = set(cfg) - SCALE_KEYS
    if unknown:
        raise ValueError(f"unknown scale protocol key(s) {sorted(unknown)}")
    controllers = list(cfg.get("controllers", []))
    if not controllers:
        raise ValueError("controllers: a scale protocol needs at least one controller")
    parsed = [parse_controller(str(c)) for c in controllers]
    blocks = cfg.get("blocks", [])
    if not blocks:
        raise ValueError("blocks: a scale protocol needs at least one [[blocks]] table")
    seed0 = int(cfg.get("base_seed", 1000))
    gif_n = cfg.get("animation_n")
    first_learned = next((c for c, _ in parsed if c != "expert"), None)
    out, seen = [], set()
    for k, block in enumerate(blocks):
        bad = set(block) - BLOCK_KEYS
        if bad:
            raise ValueError(f"blocks[{k}]: unknown key(s) {sorted(bad)}")
        sizes = block.get("sizes", [])
        start = block.get("start", "")
        if start not in ("", "lattice"):
            raise ValueError(f"blocks[{k}].start must be 'lattice' (a hold block), got {start!r}")
        trials, dur = block.get("trials", 0), block.get("duration_s", 60.0)
        if not isinstance(trials, int) or not isinstance(dur, (int, float)):
            raise ValueError(f"blocks[{k}]: trials must be an integer and duration_s a number")
        if (
            not isinstance(sizes, list)
            or not sizes
            or any(not isinstance(n, int) or isinstance(n, bool) or n < 2 for n in sizes)
        ):
            raise ValueError(f"blocks[{k}].sizes must be a non-empty list of integers >= 2")
        if not 1 <= trials < 100 or dur <= 0:
            raise ValueError(f"blocks[{k}]: trials must be in 1..99 and duration_s > 0")
        for n in sizes:
            if (start, n) in seen:
                raise ValueError(f"blocks[{k}].sizes: N = {n} is in two blocks")
            seen.add((start, n))
            for s in range(trials):
                for ctrl, teacher in parsed:
                    out.append(
                        Trial(
                            HOLD if start else "scale",
                            "triangulation",
                            ctrl,
                            n,
                            seed0 + 100 * n + s,
                            dur,
                            record=s == 0 and bool(cfg.get("record_first", True)),
                            animate=s == 0 and n == gif_n and ctrl == first_learned and not start,
                            expert=teacher,
                            start=start,
                        )
                    )
    return out


def _stats(rows: list[dict]) -> tuple[float, float, float, float]:
    """Median, 25th and 75th percentile of Ē_g/d* (%), and success@10 % (%)."""
    ge = 100 * np.array([r["group_error"] for r in rows])
    return (
        float(np.median(ge)),
        float(np.percentile(ge, 25)),
        float(np.percentile(ge, 75)),
        100 * float(np.mean([r["success_10"] for r in rows])),
    )


def scale_table(rows: list[dict]) -> tuple[list[int], list[str], dict]:
    """Sizes, controller labels (in first-seen order) and ``{(label, N): rows}``."""
    cells: dict = {}
    labels: list[str] = []
    for r in rows:
        lab = label(r)
        if lab not in labels:
            labels.append(lab)
        cells.setdefault((lab, r["num_robots"]), []).append(r)
    return sorted({r["num_robots"] for r in rows}), labels, cells


def write_scale_summary(rows: list[dict], out_dir: Path, header: str) -> str:
    """``summary.md`` and ``results.json``: per N and controller, starts, success@10 % and the
    median Ē_g/d* with its interquartile range."""
    from bulletform.evaluation.report import cpu_listing, save_report

    hold = [r for r in rows if r.get("group") == HOLD]
    sizes, labels, cells = scale_table([r for r in rows if r.get("group") != HOLD])
    lines = [
        f"# bulletform team-size evaluation — {header}",
        "",
        "Ē_g/d* = mean of E_g/d* over the last 20 s (docs/design.md); success@10 % = its 20 s "
        "trailing mean stays below 10 % from some time to the end. Each cell: success@10 % "
        "(starts), median Ē_g/d* [25th–75th percentile]. The same starts for every controller.",
        "",
        f"CPU: {cpu_listing(rows)}.",
        "",
        *_cell_table(sizes, labels, cells),
        "",
    ]
    if hold:
        lines += _hold_lines(hold)
    return save_report(out_dir, lines, rows)


def _hold_lines(rows: list[dict]) -> list[str]:
    """The hold table: teams started in an exact triangulation (every Gabriel edge at d*)."""
    sizes, labels, cells = scale_table(rows)
    dur = sorted({r["duration_s"] for r in rows})
    lines = [
        f"## Hold: from an exact triangulation ({', '.join(f'{d:g}' for d in dur)} s)",
        "",
        "The robots start on the N sites of a triangular lattice of spacing d* nearest to a site "
        "(E_g/d* = 0 at t = 0), headings from the seed. Each cell as above.",
        "",
        *_cell_table(sizes, labels, cells),
        "",
    ]
    return lines


def _cell_table(sizes: list[int], labels: list[str], cells: dict) -> list[str]:
    """Markdown rows: per N and controller, success@10 % (starts), median Ē_g/d* [IQR]."""
    lines = ["| N | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for n in sizes:
        row = [str(n)]
        for lab in labels:
            got = cells.get((lab, n))
            if not got:
                row.append("–")
                continue
            med, lo, hi, ok = _stats(got)
            row.append(f"{ok:.0f} % ({len(got)}), {med:.2f} % [{lo:.2f}–{hi:.2f}]")
        lines.append("| " + " | ".join(row) + " |")
    return lines


def write_scale_figure(rows: list[dict], out_dir: Path) -> str:
    """``scale.png``: median Ē_g/d* (interquartile bars, log scale) and success@10 % against N."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes, labels, cells = scale_table([r for r in rows if r.get("group") != HOLD])
    fig, (ax_e, ax_s) = plt.subplots(1, 2, figsize=(11, 4))
    for lab in labels:
        ns = [n for n in sizes if (lab, n) in cells]
        st = np.array([_stats(cells[(lab, n)]) for n in ns])
        ax_e.errorbar(ns, st[:, 0], yerr=[st[:, 0] - st[:, 1], st[:, 2] - st[:, 0]], marker="o",
                      capsize=3, label=lab)  # fmt: skip
        ax_s.plot(ns, st[:, 3], marker="o", label=lab)
    ax_e.set_yscale("log")
    ax_e.axhline(10, color="grey", lw=0.8, ls="--")
    ax_e.set_xlabel("number of robots N")
    ax_e.set_ylabel("median Ē_g/d* (%)")
    ax_s.set_xlabel("number of robots N")
    ax_s.set_ylabel("success@10 % (%)")
    ax_s.set_ylim(-5, 105)
    ax_s.legend(fontsize=8)
    fig.tight_layout()
    path = Path(out_dir) / "scale.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name
