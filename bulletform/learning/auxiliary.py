"""The auxiliary loss (``TrainConfig.aux_loss_weight``): a linear layer on each robot's own CNN
feature, before the GNN, regresses the teacher's action beside the network's output.

Deep supervision of the encoder: the robot's own map shows its Gabriel neighbours, so it holds
most of eq. (7)'s term, and the layer asks the encoder to carry that part of the action by
itself. The layer trains with an optimiser of its own and never ships: the policy's weights
and its forward pass are the paper's.
"""

from __future__ import annotations

import torch
from torch import nn

from bulletform.learning.batch import TeamBatch
from bulletform.policy.model import FormationPolicy


def uses_aux(config) -> bool:
    """Whether any part of a run (its settings or a stage's) gives the auxiliary loss a weight."""
    return config.aux_loss_weight > 0 or any(s.get("aux_loss_weight", 0) > 0 for s in config.stages)


class AuxiliaryHead:
    """``nn.Linear(features, 2)`` and its RMSprop; its initial weights come from ``seed`` alone,
    so making it leaves torch's global random state, and the run's draws, as they were."""

    def __init__(self, features: int, lr: float, seed: int):
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.layer = nn.Linear(features, 2)
        self.optim = torch.optim.RMSprop(self.layer.parameters(), lr=lr)

    def state_dict(self) -> dict:
        return {"layer": self.layer.state_dict(), "optimizer": self.optim.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.layer.load_state_dict(state["layer"])
        self.optim.load_state_dict(state["optimizer"])


def features_of(forward, model: FormationPolicy, maps: torch.Tensor) -> torch.Tensor:
    """Each robot's CNN feature ``(B, F)`` by the learner's ``forward`` (its sparse first blocks
    when it has them, else ``model.encoder``)."""
    return forward.features(maps) if hasattr(forward, "features") else model.encoder(maps)


def outputs(forward, model: FormationPolicy, batch: TeamBatch, aux: AuxiliaryHead | None):
    """The network's actions ``(ΣN, 2)`` for ``batch`` and, with ``aux``, the auxiliary layer's
    ``(ΣN, 2)`` from the same features (None without): one pass of the encoder for both."""
    if aux is None:
        return forward(batch.maps, batch.edge_index), None
    x = features_of(forward, model, batch.maps)
    return model.head(model.gnn(x, batch.edge_index)), aux.layer(x)
