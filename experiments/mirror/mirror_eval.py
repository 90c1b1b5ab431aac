"""A one-off test, not part of the package: the shipped policies made mirror-symmetric.

Each robot acts with the mean of the network's action on its own map and, on its map mirrored
left-right (body-frame y -> -y, cell column j -> 99 - j), the network's action with the two
wheels swapped, every robot's mirrored map going through the same graph (a reflected world).
The tasks are symmetric under that reflection and so is the expert; the network is not (at the
expert's formations it turns left, README "A mirror-symmetric policy"). This script patches ``Policy.act`` and runs ``python -m bulletform evaluate`` with the given arguments:

    python experiments/mirror/mirror_eval.py --policy triangulation --num-robots 9 --trials 10 \\
        --duration 60 --seed 90000 --workers 2 --no-figures --out experiments/mirror/report/n9
"""

import sys

import numpy as np

from bulletform.cli import evaluate
from bulletform.kinematics import forward_deadband
from bulletform.policy import checkpoint


def mirrored_act(self, obs, decentralized=False):
    if self._fast is None or decentralized:
        raise RuntimeError("this test patches the fast batched path only (what evaluation uses)")
    occ, gso = obs["occupancy"], obs["gso"]
    acts = [f.act(occ, gso) for f in self._fast]
    acts += [f.act(occ[:, :, ::-1], gso)[:, ::-1] for f in self._fast]
    return forward_deadband(np.mean(acts, axis=0).astype(np.float32), self.forward_deadband)


checkpoint.Policy.act = mirrored_act
checkpoint.Policy.__call__ = mirrored_act

if __name__ == "__main__":
    sys.exit(evaluate.main(sys.argv[1:]))
