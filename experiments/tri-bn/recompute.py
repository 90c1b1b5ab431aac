"""Issue 54, lever "recompute BatchNorm statistics after averaging": the weight average's
running means and variances are the mean of three networks' statistics, not the statistics of
the averaged network's own activations. This re-estimates them (cumulative average,
``momentum=None``) from ``--batches`` mini-batches drawn as the recipe's last stage draws them
(one team size per batch from ``--sizes``, ``ceil(16 / N)`` whole-team snapshots) from a run's
data set, the weights untouched. With its defaults and the recipe's last data set it draws the
very batches the trainer's ``batchnorm_batches = 400`` draws (a generator seeded 0, the recipe's
seed), and writes the same tensors.

    python experiments/tri-bn/recompute.py runs/tri-swa-3.pt --data runs/triangulation/dataset-ep0531 --out runs/tri-swa-3-bn.pt
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from torch import nn

from bulletform.learning.batch import draw_one_size, team_batch
from bulletform.learning.batchnorm import recompute_batchnorm
from bulletform.learning.dataset import MixedTeamDataset
from bulletform.policy.checkpoint import (
    atomic_torch_save,
    model_from_checkpoint,
    policy_fingerprint,
    read_checkpoint,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policy", type=Path, help="the policy file whose statistics are redone")
    parser.add_argument("--data", type=Path, required=True, help="a run's data set folder")
    parser.add_argument("--sizes", type=int, nargs="+", default=[4, 5, 5, 6, 7, 8, 9, 20])
    parser.add_argument("--batches", type=int, default=400)
    parser.add_argument("--batch-size", type=int, default=16, help="robots per mini-batch")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    torch.set_num_threads(1)
    data = read_checkpoint(args.policy)
    model = model_from_checkpoint(data, str(args.policy))
    norms = [m for m in model.modules() if isinstance(m, nn.BatchNorm2d)]
    before = [m.running_var.clone() for m in norms]
    stored = json.loads((args.data / "meta.json").read_text())["team_sizes"]
    D = MixedTeamDataset(args.data, stored)
    records_of = D.records_of()
    rng = np.random.default_rng(args.seed)

    def batches():
        for _ in range(args.batches):
            teams = D.get_teams(draw_one_size(rng, tuple(args.sizes), records_of, args.batch_size))
            yield team_batch(teams, [np.ones(len(t[0]), bool) for t in teams])

    recompute_batchnorm(model, batches())
    D.close()
    for k, (m, b) in enumerate(zip(norms, before, strict=True)):
        ratio = (b / m.running_var.clamp_min(1e-12)).median().item()
        print(f"BatchNorm {k}: median running var before / after = {ratio:.3f}")
    meta = dict(data["metadata"])
    meta["batchnorm_recomputed"] = {
        "from": {"path": str(args.policy), "sha256": policy_fingerprint(args.policy)},
        "data": str(args.data),
        "batches": args.batches,
        "sizes": args.sizes,
        "seed": args.seed,
    }
    state = {k: v.clone() for k, v in model.state_dict().items()}
    atomic_torch_save({**data, "state_dict": state, "metadata": meta}, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
