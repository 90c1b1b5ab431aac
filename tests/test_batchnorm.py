"""BatchNorm statistics re-estimated for a network's own weights (learning.batchnorm), checked
against the channel statistics of its first two convolutions computed here by hand."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from bulletform.learning.batch import team_batch
from bulletform.learning.batchnorm import recompute_batchnorm
from bulletform.policy.model import FormationPolicy, PolicyConfig


def _batches(seeds, n=4):
    """Teams of ``n`` robots on a ring graph, sparse random maps (about 1 % occupied)."""
    out = []
    ring = np.roll(np.eye(n), 1, axis=1)
    gso = ((ring + ring.T) > 0).astype(np.float32)
    for s in seeds:
        rng = np.random.default_rng(s)
        maps = (rng.random((n, 100, 100)) < 0.01).astype(np.float32)
        out.append(team_batch([(maps, gso, np.zeros((n, 2), np.float32))], np.ones(n, bool)))
    return out


def _by_hand(model, batches):
    """Each batch's channel mean and unbiased variance at the first two BatchNorms (the second's
    input is the first block in training mode: normalised by its own batch statistics), averaged
    over the batches."""
    b0, b1 = model.encoder.blocks[0], model.encoder.blocks[1]
    stats = {0: [], 1: []}
    with torch.no_grad():
        for batch in batches:
            y = b0[0](batch.maps)
            stats[0].append((y.mean((0, 2, 3)), y.var((0, 2, 3), unbiased=True)))
            z = F.batch_norm(y, None, None, b0[1].weight, b0[1].bias, training=True, eps=b0[1].eps)
            z = b0[3](F.relu(z))
            y1 = b1[0](z)
            stats[1].append((y1.mean((0, 2, 3)), y1.var((0, 2, 3), unbiased=True)))
    return {k: [torch.stack(s).mean(0) for s in zip(*v, strict=True)] for k, v in stats.items()}


def test_statistics_are_the_mean_of_the_batches_own_and_the_weights_stay():
    torch.manual_seed(0)
    model = FormationPolicy(PolicyConfig()).eval()
    weights = {k: v.clone() for k, v in model.state_dict().items() if "running" not in k}
    batches = _batches([1, 2, 3])
    want = _by_hand(model, batches)
    assert recompute_batchnorm(model, iter(batches)) == 3
    for k, block in ((0, model.encoder.blocks[0]), (1, model.encoder.blocks[1])):
        bn = block[1]
        torch.testing.assert_close(bn.running_mean, want[k][0], rtol=1e-4, atol=1e-6)
        torch.testing.assert_close(bn.running_var, want[k][1], rtol=1e-4, atol=1e-6)
        assert bn.momentum == 0.1 and int(bn.num_batches_tracked) == 3
    assert not model.training  # the mode it came in
    state = model.state_dict()
    assert all(torch.equal(state[k], v) for k, v in weights.items() if "num_batches" not in k)


def test_no_batches_is_refused_and_leaves_the_statistics():
    model = FormationPolicy(PolicyConfig())
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(ValueError, match="no mini-batches"):
        recompute_batchnorm(model, [])
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
