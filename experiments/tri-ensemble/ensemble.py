"""Issue 54, lever "average the actions of independently tuned networks": one ensemble file
(``bulletform.policy.checkpoint.save_ensemble``; every robot runs each member and applies the
mean of their wheel speeds) from policy files or shipped names, to ask how much of the learned
error near the formation is particular to one network's weights (averaging removes that part)
and how much all members share.

    python experiments/tri-ensemble/ensemble.py triangulation runs/tri-ft-batch64.pt --out runs/tri-ens2.pt
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bulletform.policy.checkpoint import (
    models_from_checkpoint,
    policy_fingerprint,
    read_checkpoint,
    resolve,
    save_ensemble,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("members", nargs="+", help="policy files or shipped names (at least 2)")
    parser.add_argument("--out", type=Path, required=True, help="the ensemble policy file")
    args = parser.parse_args()
    if len(args.members) < 2:
        raise SystemExit("an ensemble needs at least 2 members")
    datas = [read_checkpoint(resolve(m)) for m in args.members]
    tasks = {d.get("metadata", {}).get("task") for d in datas}
    if len(tasks) != 1:
        raise SystemExit(f"the members were trained for different tasks: {sorted(map(str, tasks))}")
    for m, d in zip(args.members, datas, strict=True):
        if "members" in d:
            raise SystemExit(f"{m} is an ensemble already; name its members instead")
        models_from_checkpoint(d, str(m))  # the architecture loads
    meta = dict(datas[0].get("metadata", {}))
    meta["ensemble"] = f"mean of the actions of {len(datas)} networks"
    meta["sources"] = [{"policy": str(m), "sha256": policy_fingerprint(m)} for m in args.members]
    save_ensemble(args.out, datas, meta)
    print(f"wrote {args.out}: {meta['ensemble']}")


if __name__ == "__main__":
    main()
