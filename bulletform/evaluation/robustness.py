"""The robustness protocol (``kind = "robustness"``, ``evaluate/robustness.toml``): every
controller on the same starts under each impairment at each strength; tables and one figure
panel per impairment of Ē_g/d* and success@10 % against the strength.

A ``[[sweeps]]`` table names an :class:`~bulletform.impairments.Impairments` ``field``, its
``values`` (the first one is the sweep's reference, e.g. 0) and optionally ``fixed`` fields
that hold for the whole sweep (``fixed = {packet_loss_burst_steps = 5}``). Controllers are
policy names or paths, ``"modular"`` and ``"expert"`` (eq. (7) on true positions). Start
seeds: ``base_seed + 100 N + s``.
"""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path

import numpy as np

from bulletform.evaluation.protocol import BUILTIN_CONTROLLERS, Trial
from bulletform.impairments import Impairments

ROBUSTNESS_KEYS = {"kind", "base_seed", "controllers", "sizes", "trials", "duration_s", "sweeps"}
SWEEP_KEYS = {"name", "field", "values", "fixed"}


def sweep_impairments(sweep: dict, value, num_robots: int, duration_s: float) -> str:
    """The canonical JSON of one sweep point's impairments ("" = none), checked.

    Settings that leave the protocol's default env as it is are dropped, so such a point shares
    the clean point's trials: the LIDAR's own range noise or dropout given again
    (:class:`~bulletform.sim.lidar.LidarConfig`'s defaults) and a burst length with no loss.
    """
    from bulletform.sim.lidar import LidarConfig

    given = {**sweep.get("fixed", {}), sweep["field"]: value}
    imp = Impairments.from_any(given, num_robots=num_robots, duration_s=duration_s)
    changed = imp.changed()
    lidar = LidarConfig()
    if changed.get("lidar_noise_std_m") == lidar.noise_std_m:
        del changed["lidar_noise_std_m"]
    if changed.get("ray_dropout") == lidar.dropout:
        del changed["ray_dropout"]
    if not imp.packet_loss:
        changed.pop("packet_loss_burst_steps", None)
    return json.dumps(changed, sort_keys=True) if changed else ""


def build_robustness_trials(cfg: dict) -> list[Trial]:
    """The trials of a ``kind = "robustness"`` protocol; bad keys, fields or values raise
    ``ValueError`` naming them before anything runs."""
    unknown = set(cfg) - ROBUSTNESS_KEYS
    if unknown:
        raise ValueError(f"unknown robustness protocol key(s) {sorted(unknown)}")
    controllers = [str(c) for c in cfg.get("controllers", [])]
    if not controllers:
        raise ValueError("controllers: a robustness protocol needs at least one controller")
    sizes = cfg.get("sizes", [5])
    if not sizes or any(not isinstance(n, int) or isinstance(n, bool) or n < 2 for n in sizes):
        raise ValueError("sizes must be a non-empty list of integers >= 2")
    trials, dur = cfg.get("trials", 10), cfg.get("duration_s", 60.0)
    if not isinstance(trials, int) or not 1 <= trials < 100:
        raise ValueError("trials must be an integer in 1..99")
    if not isinstance(dur, (int, float)) or dur <= 0:
        raise ValueError("duration_s must be a number > 0")
    sweeps = cfg.get("sweeps", [])
    if not sweeps:
        raise ValueError("sweeps: a robustness protocol needs at least one [[sweeps]] table")
    names = {f.name for f in fields(Impairments)}
    seed0 = int(cfg.get("base_seed", 3000))
    out, seen = [], set()
    for k, sw in enumerate(sweeps):
        bad = set(sw) - SWEEP_KEYS
        if bad:
            raise ValueError(f"sweeps[{k}]: unknown key(s) {sorted(bad)}")
        if sw.get("field") not in names:
            raise ValueError(
                f"sweeps[{k}].field: {sw.get('field')!r} is no impairment; {sorted(names)}"
            )
        if not isinstance(sw.get("values"), list) or not sw["values"]:
            raise ValueError(f"sweeps[{k}].values must be a non-empty list")
        for value in sw["values"]:
            for n in sizes:
                try:
                    imp = sweep_impairments(sw, value, n, float(dur))
                except (ValueError, TypeError) as exc:
                    raise ValueError(f"sweeps[{k}] ({sw['field']} = {value!r}): {exc}") from None
                for s in range(trials):
                    for ctrl in controllers:
                        t = Trial(
                            "robustness", "triangulation", ctrl, n, seed0 + 100 * n + s,
                            float(dur), impairments=imp,
                        )  # fmt: skip
                        if t.key not in seen:  # a reference point shared by sweeps runs once
                            seen.add(t.key)
                            out.append(t)
    return out


def _label(ctrl: str) -> str:
    return ctrl if ctrl in BUILTIN_CONTROLLERS else f"learned ({ctrl})"


def _cells(rows: list[dict], cfg: dict) -> tuple[list[str], dict]:
    """Controller labels and ``{(sweep k, value index, label, N): rows}``."""
    by_key: dict = {}
    for r in rows:
        by_key.setdefault((r["controller"], r["num_robots"], r.get("impairments", "")), []).append(
            r
        )
    labels: list[str] = []
    for r in rows:
        if _label(r["controller"]) not in labels:
            labels.append(_label(r["controller"]))
    cells: dict = {}
    dur = float(cfg.get("duration_s", 60.0))
    for k, sw in enumerate(cfg["sweeps"]):
        for v, value in enumerate(sw["values"]):
            for ctrl in {r["controller"] for r in rows}:
                for n in cfg.get("sizes", [5]):
                    got = by_key.get((ctrl, n, sweep_impairments(sw, value, n, dur)))
                    if got:
                        cells[(k, v, _label(ctrl), n)] = got
    return labels, cells


def _stats(rows: list[dict]) -> tuple[float, float, float, float, float | None]:
    """Median, quartiles of Ē_g/d* (%), success@10 % (%) and the median recovery time (s)."""
    ge = 100 * np.array([r["group_error"] for r in rows])
    rec = [r["recovery_s_10"] for r in rows if r.get("recovery_s_10") is not None]
    return (
        float(np.median(ge)),
        float(np.percentile(ge, 25)),
        float(np.percentile(ge, 75)),
        100 * float(np.mean([r["success_10"] for r in rows])),
        float(np.median(rec)) if rec else None,
    )


def write_robustness_summary(rows: list[dict], out_dir: Path, header: str, cfg: dict) -> str:
    """``summary.md`` and ``results.json``: per sweep, a table of strength × (controller, N)."""
    from bulletform.evaluation.report import cpu_listing, save_report

    labels, cells = _cells(rows, cfg)
    sizes = cfg.get("sizes", [5])
    lines = [
        f"# bulletform robustness evaluation — {header}",
        "",
        "Each cell: success@10 % (starts), median Ē_g/d* [25th–75th percentile] and, after the "
        "sweep's first value, × that value's median. Robot stops: the median time from the stop "
        "until E_g/d* stays below 10 % (recovery; robots that never recover are left out of it, "
        "their starts count as failures in success). The same starts for every controller and "
        "strength. The expert acts on true positions (no LIDAR, no messages); the modular "
        "baseline sends no messages.",
        "",
        f"CPU: {cpu_listing(rows)}.",
    ]
    cols = [(lab, n) for n in sizes for lab in labels]
    for k, sw in enumerate(cfg["sweeps"]):
        fixed = ", ".join(f"{a} = {b}" for a, b in sw.get("fixed", {}).items())
        lines += [
            "",
            f"## {sw.get('name', sw['field'])}",
            "",
            f"`{sw['field']}`" + (f", with {fixed}" if fixed else ""),
            "",
            "| value | " + " | ".join(f"{lab}, N = {n}" for lab, n in cols) + " |",
            "|---|" + "---|" * len(cols),
        ]
        for v, value in enumerate(sw["values"]):
            row = [json.dumps(value) if not isinstance(value, (int, float)) else f"{value:g}"]
            for lab, n in cols:
                got = cells.get((k, v, lab, n))
                if not got:
                    row.append("–")
                    continue
                med, lo, hi, ok, rec = _stats(got)
                cell = f"{ok:.0f} % ({len(got)}), {med:.2f} % [{lo:.2f}–{hi:.2f}]"
                ref = cells.get((k, 0, lab, n))
                if v and ref:
                    cell += f", ×{med / max(_stats(ref)[0], 1e-9):.2f}"
                if rec is not None:
                    cell += f", recovery {rec:.1f} s"
                row.append(cell)
            lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    return save_report(out_dir, lines, rows)


def _tick(value) -> str:
    """A sweep value on the figure's axis: a number, or for robot events how many robots."""
    if isinstance(value, list):
        return str(len(value))
    return f"{value:g}" if isinstance(value, (int, float)) else json.dumps(value)


def write_robustness_figure(rows: list[dict], out_dir: Path, cfg: dict) -> str:
    """``robustness.png``: one panel per sweep, median Ē_g/d* against the strength, one curve per
    controller and team size (markers: success@10 % below 90 % hollow)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels, cells = _cells(rows, cfg)
    sweeps = cfg["sweeps"]
    cols = min(3, len(sweeps))
    nrows = -(-len(sweeps) // cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 3.4 * nrows), squeeze=False)
    styles = ["-", "--", ":", "-."]
    for k, sw in enumerate(sweeps):
        ax = axes[k // cols][k % cols]
        ticks = [_tick(v) for v in sw["values"]]
        for c, lab in enumerate(labels):
            for s, n in enumerate(cfg.get("sizes", [5])):
                pts = [
                    (v, _stats(cells[(k, v, lab, n)]))
                    for v in range(len(ticks))
                    if (k, v, lab, n) in cells
                ]
                if not pts:
                    continue
                x = [p[0] for p in pts]
                y = [p[1][0] for p in pts]
                line = ax.plot(x, y, styles[s % 4], color=f"C{c}", label=f"{lab}, N = {n}")[0]
                weak = [(xi, yi) for xi, yi, p in zip(x, y, pts, strict=True) if p[1][3] < 90]
                ax.plot(x, y, "o", color=line.get_color(), ms=4)
                if weak:
                    ax.plot(
                        *zip(*weak, strict=True), "o", mfc="white", color=line.get_color(), ms=7
                    )
        ax.set_xticks(range(len(ticks)))
        ax.set_xticklabels(ticks, fontsize=7)
        if isinstance(sw["values"][0], list):
            ax.set_xlabel(f"robots ({sw['field']})", fontsize=8)
        ax.set_title(sw.get("name", sw["field"]), fontsize=9)
        ax.set_yscale("log")
        ax.axhline(10, color="grey", lw=0.8, ls="--")
        ax.set_ylabel("median Ē_g/d* (%)", fontsize=8)
    for k in range(len(sweeps), nrows * cols):
        axes[k // cols][k % cols].axis("off")
    axes[0][0].legend(fontsize=6)
    fig.tight_layout()
    path = Path(out_dir) / "robustness.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name
