"""A one-off test, not part of the package: the shipped triangulation network with a degree cap.

Each robot multiplies the sum of its neighbours' features (eq. 5, [S X]_i) by min(1, D / d_i),
d_i its number of Gabriel neighbours and D = 4 (``CAP_DEGREE``), the largest degree in a 5-robot
team, so a robot with more neighbours than training ever showed hears a sum of the size it was
trained on. Teams of up to 5 robots are unchanged. This script patches ``AggregationGNN.forward``
(evaluation's workers fork, so they inherit it) and runs ``python -m bulletform evaluate`` with
the given arguments:

    python experiments/degree-cap/capdeg_eval.py --policy triangulation --num-robots 9 --trials 10 \\
        --duration 60 --seed 90000 --workers 2 --no-figures --out experiments/degree-cap/report/n9
"""

import os
import sys

import torch

from bulletform.cli import evaluate
from bulletform.policy import aggregation_gnn

D = float(os.environ.get("CAP_DEGREE", "4"))


def capped_forward(self, x, edge_index):
    ones = torch.ones(edge_index.shape[1], dtype=x.dtype)
    degree = torch.zeros(x.shape[0], dtype=x.dtype).index_add_(0, edge_index[1], ones)
    scale = torch.clamp(D / degree.clamp(min=1.0), max=1.0)[:, None]
    z = [x]
    for _ in range(self.k):
        z.append(self.propagate(edge_index, x=z[-1]) * scale)
    return self.activation(self.lin(torch.cat(z, dim=-1)))


aggregation_gnn.AggregationGNN.forward = capped_forward

if __name__ == "__main__":
    sys.exit(evaluate.main(sys.argv[1:]))
