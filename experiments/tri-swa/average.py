"""Issue 54, lever "average the last snapshots' weights": one network whose every tensor is the
mean of kept policy snapshots of one run (``bulletform.policy.checkpoint.mean_weights``; what
``average_kept`` makes a training run end with), so it acts at one network's cost.

    python experiments/tri-swa/average.py runs/triangulation/policies/ep0540.pt runs/triangulation/policies/ep0550.pt runs/triangulation/policies/ep0560.pt --out runs/tri-swa-3.pt
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bulletform.policy.checkpoint import (
    atomic_torch_save,
    mean_weights,
    policy_fingerprint,
    read_checkpoint,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("snapshots", nargs="+", type=Path, help="policy files of one run")
    parser.add_argument("--out", type=Path, required=True, help="the averaged policy file")
    args = parser.parse_args()
    snaps = [read_checkpoint(p) for p in args.snapshots]
    if any(s["config"] != snaps[0]["config"] for s in snaps):
        raise SystemExit("the snapshots' network configs differ")
    meta = dict(snaps[0]["metadata"])
    meta["weight_average_of"] = [
        {"path": str(p), "sha256": policy_fingerprint(p)} for p in args.snapshots
    ]
    state = mean_weights([s["state_dict"] for s in snaps])
    atomic_torch_save({**snaps[0], "state_dict": state, "metadata": meta}, args.out)
    print(f"wrote {args.out}: mean of {len(snaps)} snapshots")


if __name__ == "__main__":
    main()
