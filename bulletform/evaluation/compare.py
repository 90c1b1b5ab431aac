"""Paired comparison of evaluation folders: the same random starts under two or more controllers.

Rows of ``trials.jsonl`` pair up when they share task, team size, seed, duration, hand-over and
impairments (the controller and the group differ); each source reports median, mean ± SD and success@10 %
over the paired starts, and every source after the first is set against the first by an exact
two-sided sign test on Ē_g/d*, per group of starts and, where there are several groups, over
all of them (pure functions; the CLI is ``python -m bulletform compare``).
"""

from __future__ import annotations

import json
import math
import statistics
from dataclasses import dataclass
from pathlib import Path

from bulletform.tasks import TASKS


@dataclass(frozen=True)
class Source:
    """A folder holding ``trials.jsonl``, optionally restricted to one controller."""

    folder: Path
    controller: str | None = None

    @classmethod
    def parse(cls, text: str) -> Source:
        """``DIR`` or ``DIR@CONTROLLER`` (the controller as the rows name it, e.g. ``expert``)."""
        folder, sep, ctrl = text.partition("@")
        if sep and not ctrl:
            raise ValueError(f"{text!r}: nothing after '@' (write DIR or DIR@CONTROLLER)")
        return cls(Path(folder), ctrl or None)

    @property
    def label(self) -> str:
        return f"{self.folder}@{self.controller}" if self.controller else str(self.folder)


def start_key(row: dict) -> tuple:
    """What makes two rows the same start: task, team size, seed, duration (s), hand-over (s),
    the impairments (their JSON as the row records it; "" = none) and the start ("" = the seed's
    random start, "lattice" = the hold row's)."""
    return (
        row["task"],
        row.get("num_robots"),
        int(row["seed"]),
        float(row["duration_s"]),
        float(row.get("handover_s") or 0.0),
        str(row.get("impairments") or ""),
        str(row.get("start") or ""),
    )


def superseded_weights(source: Source) -> list[str]:
    """Notes on rows of ``source`` replaced by a later row of the same start and controller that
    ran other weights (``policy_sha256``): a label that held two networks."""
    path = source.folder / "trials.jsonl"
    seen: dict[tuple, str] = {}
    pairs: set[tuple[str, str, str]] = set()
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
            key, ctrl = start_key(row), row["controller"]
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue
        if source.controller is not None and ctrl != source.controller:
            continue
        sha = row.get("policy_sha256")
        if sha is None:
            continue
        before = seen.get((ctrl, *key))
        if before is not None and before != sha:
            pairs.add((ctrl, before[:8], sha[:8]))
        seen[(ctrl, *key)] = sha
    return [
        f"{source.label}: {ctrl!r} rows of weights {old}... were replaced by later rows of "
        f"{new}... on the same starts; the later ones are compared"
        for ctrl, old, new in sorted(pairs)
    ]


def load_rows(source: Source) -> dict[tuple, dict]:
    """start key -> row of ``source`` (the latest row of a key wins, as ``--resume`` keeps it).

    Lines cut by an interruption are skipped. Raises ``ValueError`` when the folder has no
    ``trials.jsonl``, when ``source.controller`` names no row, or when two controllers share a
    start and ``source`` does not say which one to take.
    """
    path = source.folder / "trials.jsonl"
    if not path.is_file():
        raise ValueError(f"{source.folder}: no trials.jsonl (not an evaluation folder)")
    rows: dict[tuple, dict] = {}
    controllers: dict[tuple, set[str]] = {}
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
            key = start_key(row)
            ctrl = row["controller"]
            float(row["group_error"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue
        if source.controller is not None and ctrl != source.controller:
            continue
        rows[key] = row
        controllers.setdefault(key, set()).add(ctrl)
    if not rows:
        which = f" with controller {source.controller!r}" if source.controller else ""
        raise ValueError(f"{source.folder}: no finished trials{which}")
    shared = sorted({c for cs in controllers.values() if len(cs) > 1 for c in cs})
    if shared:
        raise ValueError(
            f"{source.folder}: controllers {', '.join(shared)} ran the same starts; "
            f"name one, e.g. {source.folder}@{shared[0]}"
        )
    return rows


def sign_test(wins: int, losses: int) -> float:
    """Exact two-sided sign test: P(a split at least this uneven | each start a fair coin).

    Ties are left out by the caller. ``sign_test(1, 4)`` = 2 · (1 + 5) / 32 = 0.375.
    """
    if wins < 0 or losses < 0:
        raise ValueError("wins and losses must be >= 0")
    n = wins + losses
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(wins, losses) + 1))
    return min(1.0, 2.0 * tail / 2**n)


@dataclass(frozen=True)
class Summary:
    """One source over the paired starts; errors in % of d*."""

    n: int
    median: float
    mean: float
    sd: float
    success_10: int
    worst: float


def summarise(errors_pct: list[float], successes: list[bool]) -> Summary:
    """Median, mean, sample SD (0 for one start), success@10 % count and the worst Ē_g/d*."""
    return Summary(
        n=len(errors_pct),
        median=statistics.median(errors_pct),
        mean=statistics.fmean(errors_pct),
        sd=statistics.stdev(errors_pct) if len(errors_pct) > 1 else 0.0,
        success_10=sum(bool(s) for s in successes),
        worst=max(errors_pct),
    )


def paired_groups(tables: list[dict[tuple, dict]]) -> dict[tuple, list[tuple]]:
    """(task, team size, duration, hand-over, impairments, start) -> the sorted start keys every
    source has."""
    common = set(tables[0]).intersection(*tables[1:])
    groups: dict[tuple, list[tuple]] = {}
    for key in sorted(common, key=lambda k: (k[0], k[1] or 0, k[3], k[4], k[5], k[6], k[2])):
        task, n, seed, duration, handover, impairments, start = key
        groups.setdefault((task, n, duration, handover, impairments, start), []).append(key)
    return groups


def _group_title(group: tuple) -> str:
    task, n, duration, handover, impairments, start = group
    title = f"{task}" + (f", N = {n}" if TASKS[task].team_size is None else "")
    title += f", {duration:g} s"
    title += f", expert for the first {handover:g} s" if handover else ""
    title += f", impairments `{impairments}`" if impairments else ""
    return title + (f", start {start}" if start else "")


def _differences(rows: list[dict], label: str) -> list[str]:
    """Notes on what makes learned rows of one source not bit-comparable with the others'."""
    notes = []
    for field, what in (("physics", "physics"), ("cpu", "CPU"), ("policy_sha256", "weights")):
        values = sorted({str(r.get(field, "not recorded")) for r in rows})
        if len(values) > 1:
            notes.append(f"{label}: rows ran on {len(values)} {what} ({', '.join(values)})")
    return notes


def compare(sources: list[Source], per_start: bool = True) -> str:
    """The markdown comparison of ``sources`` (at least two) over the starts they share."""
    if len(sources) < 2:
        raise ValueError("give at least two evaluation folders to compare")
    tables = [load_rows(s) for s in sources]
    groups = paired_groups(tables)
    if not groups:
        raise ValueError(
            "the folders share no start (same task, team size, seed, duration, hand-over and "
            "impairments)"
        )
    labels = [chr(ord("A") + i) for i in range(len(sources))]
    out = ["# Paired comparison", ""]
    out += [f"- {lab}: `{s.label}`" for lab, s in zip(labels, sources, strict=True)]
    notes = [n for s in sources for n in superseded_weights(s)]
    for lab, table in zip(labels, tables, strict=True):
        notes += _differences(list(table.values()), lab)
    for field, what in (("physics", "physics"), ("cpu", "CPU")):
        if len({str(r.get(field)) for t in tables for r in t.values()}) > 1:
            notes.append(
                f"the sources differ in {what}: learned trials are not bit-comparable across "
                "them, read the pairing statistically"
            )
    out += [""] + [f"Note: {n}." for n in notes] + ([""] if notes else [])
    pooled = [[0, 0] for _ in sources]  # per source: lower, higher than A over every group
    for group, keys in groups.items():
        out += [f"## {_group_title(group)}: {len(keys)} starts", ""]
        errors = [[100 * t[k]["group_error"] for k in keys] for t in tables]
        if per_start:
            out += ["| seed | " + " | ".join(f"{lab} Ē_g/d* %" for lab in labels) + " |"]
            out += ["|---|" + "---|" * len(labels)]
            for i, k in enumerate(keys):
                cells = []
                for t, e in zip(tables, errors, strict=True):
                    mark = "" if t[k].get("success_10") else " ✗"
                    cells.append(f"{e[i]:.2f}{mark}")
                out += [f"| {k[2]} | " + " | ".join(cells) + " |"]
            out += ["", "✗: not a success at 10 %.", ""]
        out += [
            "| source | starts | median % | mean ± SD % | success@10 % | worst % | against A |",
            "|---|---|---|---|---|---|---|",
        ]
        for j, (lab, t, e) in enumerate(zip(labels, tables, errors, strict=True)):
            s = summarise(e, [t[k].get("success_10", False) for k in keys])
            versus = "—"
            if j:
                lower = sum(b < a for a, b in zip(errors[0], e, strict=True))
                higher = sum(b > a for a, b in zip(errors[0], e, strict=True))
                pooled[j][0] += lower
                pooled[j][1] += higher
                p = sign_test(lower, higher)
                versus = f"lower on {lower}, higher on {higher}; sign test p = {p:.3g}"
            out += [
                f"| {lab} | {s.n} | {s.median:.2f} | {s.mean:.2f} ± {s.sd:.2f} | "
                f"{s.success_10} / {s.n} | {s.worst:.2f} | {versus} |"
            ]
        out += [""]
    if len(groups) > 1:
        total = sum(len(keys) for keys in groups.values())
        out += [f"## All {len(groups)} groups: {total} starts", ""]
        out += ["| source | against A |", "|---|---|"]
        for j in range(1, len(sources)):
            lower, higher = pooled[j]
            out += [
                f"| {labels[j]} | lower on {lower}, higher on {higher}; "
                f"sign test p = {sign_test(lower, higher):.3g} |"
            ]
        out += [""]
    return "\n".join(out)
