"""The default network of 2026-12-24 (``train/triangulation.toml``'s run, whose ``policy.pt`` is
the mean of its networks after episodes 540, 550 and 560) in a report of record: its trials ran
with ``runs/tri-swa-3.pt``, whose tensors equal the shipped ``triangulation.pt``'s (the files
differ in metadata only; ``torch.equal`` on every key is checked here first). The report's rows
of the former default (the chain network, SHA-256 ``25a0d2fb54a1...``, in git history at commit
d9d0780) are dropped with their episode files; the new rows take the shipped name and its
SHA-256, and keep the file they ran in ``ran_with``. Episode files follow the rows.

    python experiments/ship-2026-12-24/merge_rows.py experiments/tri-swa/report-scale reports/scale
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "bulletform" / "policy" / "weights" / "triangulation.pt"
RAN = ROOT / "runs" / "tri-swa-3.pt"
FORMER = "25a0d2fb54a1"  # the chain network's SHA-256, first 12 digits
NAME = "triangulation"


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def check_same_tensors() -> None:
    a = torch.load(SHIPPED, weights_only=True)["state_dict"]
    b = torch.load(RAN, weights_only=True)["state_dict"]
    if set(a) != set(b) or not all(torch.equal(a[k], b[k]) for k in a):
        raise SystemExit(f"{RAN} and {SHIPPED} hold different weights")


def main(src: Path, dst: Path) -> None:
    check_same_tensors()
    ran, shipped = sha(RAN), sha(SHIPPED)
    tag = "runs/tri-swa-3.pt"
    file_tag = "_learned-runs-tri-swa-3-pt_"
    kept, dropped = [], 0
    for line in (dst / "trials.jsonl").read_text().splitlines():
        row = json.loads(line)
        if row.get("controller") == NAME and row.get("policy_sha256", "").startswith(FORMER):
            dropped += 1
            if row.get("record"):
                (dst / "records" / row["record"]).unlink(missing_ok=True)
            continue
        kept.append(row)
    added = 0
    for line in (src / "trials.jsonl").read_text().splitlines():
        row = json.loads(line)
        if row.get("controller") != tag or row.get("policy_sha256") != ran:
            continue
        row["controller"] = NAME
        row["key"] = row["key"].replace(f"|{tag}|", f"|{NAME}|", 1)
        row["policy_sha256"] = shipped
        row["ran_with"] = {"file": tag, "sha256": ran}
        if row.get("record"):
            new = row["record"].replace(file_tag, "_learned_")
            shutil.copyfile(src / "records" / row["record"], dst / "records" / new)
            row["record"] = new
        kept.append(row)
        added += 1
    (dst / "trials.jsonl").write_text("".join(json.dumps(r) + "\n" for r in kept))
    print(f"{dst}: {dropped} rows of the former default dropped, {added} rows added")


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
