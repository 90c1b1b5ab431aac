"""BatchNorm running statistics re-estimated for a network's own weights (after a weight average,
whose running means and variances are the mean of its members' statistics, not those of its own
activations): the weights untouched, each BatchNorm's statistics the plain average over the
given mini-batches of the batch statistics that training would see.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable

import torch
from torch import nn

from bulletform.learning.batch import TeamBatch
from bulletform.policy.model import FormationPolicy


def recompute_batchnorm(model: FormationPolicy, batches: Iterable[TeamBatch]) -> int:
    """Reset every ``BatchNorm2d`` of ``model`` and re-estimate its running mean and (unbiased)
    variance as the mean, over ``batches``, of each batch's channel statistics (what
    ``momentum=None`` accumulates), by forward passes in training mode without gradients. The
    momentum and the training/eval mode are restored; returns the number of batches used.
    ``ValueError`` if ``batches`` is empty (the model is then left as it was)."""
    it = iter(batches)
    first = next(it, None)
    if first is None:
        raise ValueError("recompute_batchnorm: no mini-batches to estimate the statistics from")
    norms = [m for m in model.modules() if isinstance(m, nn.BatchNorm2d)]
    momenta = [m.momentum for m in norms]
    training = model.training
    for m in norms:
        m.reset_running_stats()
        m.momentum = None
    used = 0
    model.train()
    try:
        with torch.no_grad():
            for batch in itertools.chain([first], it):
                model(batch.maps, batch.edge_index)
                used += 1
    finally:
        for m, momentum in zip(norms, momenta, strict=True):
            m.momentum = momentum
        model.train(training)
    return used
