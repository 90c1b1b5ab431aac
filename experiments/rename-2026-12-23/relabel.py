"""The shipped names of 2026-12-23 in the reports of record: the network trained with 5 robots,
shipped as ``triangulation`` until then, is ``triangulation-paper``; the mixed-size network,
``triangulation-scale`` until then, is the default ``triangulation``. Rows keep their weights'
SHA-256 (``policy_sha256``), so each relabelled row still names the file it ran. Rows under those
two labels that ran other weights (``reports/extended`` kept 130 rows of the sum-aggregation
network of 2026-12-17, ``1942bdaf...``, under the same label as the mean one that replaced it) are
dropped: they stay in git history (commit 4e2fc17). Episode files named after a controller follow.

    python experiments/rename-2026-12-23/relabel.py reports/extended reports/scale reports/robustness
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

WEIGHTS = Path(__file__).resolve().parents[2] / "bulletform" / "policy" / "weights"
NEW = {"triangulation": "triangulation-paper", "triangulation-scale": "triangulation"}


def sha(name: str) -> str:
    return hashlib.sha256((WEIGHTS / f"{name}.pt").read_bytes()).hexdigest()


def relabel(folder: Path) -> None:
    hashes = {new: sha(new) for new in NEW.values()}
    path = folder / "trials.jsonl"
    rows, changed, dropped = [], 0, 0
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        row = json.loads(line)
        old = row.get("controller")
        if old in NEW and "policy_sha256" in row:
            new = NEW[old]
            if row["policy_sha256"] != hashes[new]:
                dropped += 1
                continue
            row["controller"] = new
            parts = row["key"].split("|")
            parts[2] = new
            row["key"] = "|".join(parts)
            changed += 1
        rows.append(row)
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    moves = []
    for f in sorted((folder / "records").glob("*.npz")) if (folder / "records").is_dir() else []:
        for old, new in NEW.items():
            tag = f"_learned-{old}_"
            if tag in f.name:
                moves.append((f, f.with_name(f.name.replace(tag, f"_learned-{new}_"))))
    for f, g in moves:  # the paper network's files first, so no new name meets an old one
        f.rename(g.with_suffix(".npz.tmp"))
    for _, g in moves:
        g.with_suffix(".npz.tmp").rename(g)
    print(
        f"{folder}: {changed} rows relabelled, {dropped} rows of other weights dropped, "
        f"{len(moves)} episode files renamed"
    )


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        relabel(Path(arg))
