"""A newly shipped default network's trials, run with a file of the same tensors, in a report of
record: ``--ran``'s tensors must equal the shipped ``triangulation.pt``'s (``torch.equal`` on every
key, checked first; the files may differ in metadata). The report's rows of the former default
(``--former``: its SHA-256's first digits) are dropped with their episode files; the new rows take
the shipped name and its SHA-256, and keep the file they ran in ``ran_with``. Episode files follow
the rows. Both of 2026-12-24's defaults came in this way:

    # train/triangulation.toml's six-stage run (the mean of episodes 540-560) replacing the chain
    # network (25a0d2fb54a1..., in git history at commit d9d0780)
    python experiments/ship-2026-12-24/merge_rows.py experiments/tri-swa/report-scale reports/scale
    # its seven-stage run (the mean of episodes 570-590) replacing that one (dd50fe8cd052...)
    python experiments/ship-2026-12-24/merge_rows.py experiments/tri-tail/report-scale reports/scale --ran runs/tri-tail-590.pt --former dd50fe8cd052
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "bulletform" / "policy" / "weights" / "triangulation.pt"
NAME = "triangulation"


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def check_same_tensors(ran_path: Path) -> None:
    a = torch.load(SHIPPED, weights_only=True)["state_dict"]
    b = torch.load(ran_path, weights_only=True)["state_dict"]
    if set(a) != set(b) or not all(torch.equal(a[k], b[k]) for k in a):
        raise SystemExit(f"{ran_path} and {SHIPPED} hold different weights")


def main(src: Path, dst: Path, tag: str, former: str) -> None:
    """Rows of controller ``tag`` (a file relative to the repository) from ``src`` into ``dst``."""
    ran_path = ROOT / tag
    check_same_tensors(ran_path)
    ran, shipped = sha(ran_path), sha(SHIPPED)
    file_tag = "_learned-" + tag.replace("/", "-").replace(".", "-") + "_"
    kept, dropped = [], 0
    for line in (dst / "trials.jsonl").read_text().splitlines():
        row = json.loads(line)
        if row.get("controller") == NAME and row.get("policy_sha256", "").startswith(former):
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
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("src", type=Path, help="report whose rows ran with --ran")
    ap.add_argument("dst", type=Path, help="report of record to merge them into")
    ap.add_argument("--ran", default="runs/tri-swa-3.pt", help="the file the trials ran with")
    ap.add_argument("--former", default="25a0d2fb54a1", help="the former default's SHA-256 prefix")
    a = ap.parse_args()
    main(a.src, a.dst, a.ran, a.former)
