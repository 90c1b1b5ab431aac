"""The DNN policy ``u_i = π(o_i; G, Θ)`` (paper eq. 3): CNN → aggregation GNN → MLP, batched and decentralised."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from bulletform.policy.aggregation_gnn import AggregationGNN
from bulletform.policy.cnn import OccupancyEncoder


@dataclass(frozen=True)
class PolicyConfig:
    """Architecture of Table 1 (defaults = the paper's)."""

    features: int = 128  # F, CNN output / GNN input
    gnn_features: int = 128  # G, GNN output
    hops: int = 1  # k
    # how neighbours combine: "add" = eq. 5's sum (the paper's), "mean" = their mean
    aggregation: str = "add"
    hidden: int = 128  # MLP width (128 → 128 → 128 → 2)

    def to_dict(self) -> dict:
        return asdict(self)


def gso_to_edge_index(gso: torch.Tensor | np.ndarray, offset: int = 0) -> torch.Tensor:
    """Directed ``edge_index (2, 2|E|)`` of a 0/1 adjacency ``(N, N)``, node ids shifted by ``offset``."""
    s = torch.as_tensor(np.asarray(gso))
    src, dst = torch.nonzero(s > 0.5, as_tuple=True)
    return torch.stack([src, dst]).long() + offset


class FormationPolicy(nn.Module):
    """Maps a team's maps and graph to normalised wheel speeds in [-1, 1] (tanh output)."""

    def __init__(self, config: PolicyConfig | None = None):
        super().__init__()
        self.config = c = config or PolicyConfig()
        self.encoder = OccupancyEncoder(c.features)
        self.gnn = AggregationGNN(c.features, c.gnn_features, k=c.hops, aggr=c.aggregation)
        self.head = nn.Sequential(
            nn.Linear(c.gnn_features, c.hidden),
            nn.ReLU(),
            nn.Linear(c.hidden, c.hidden),
            nn.ReLU(),
            nn.Linear(c.hidden, 2),
            nn.Tanh(),
        )

    def forward(self, maps: torch.Tensor, edge_index: torch.Tensor) -> torch.Tensor:
        """``maps (B, 1, 100, 100)`` float, ``edge_index (2, E)`` over the B robots (one or many graphs) → ``(B, 2)``."""
        return self.head(self.gnn(self.encoder(maps), edge_index))

    # ---- numpy conveniences -------------------------------------------------------------
    @staticmethod
    def maps_tensor(occupancy: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(occupancy, dtype=np.float32)).unsqueeze(1)

    @torch.no_grad()
    def act_batched(self, occupancy: np.ndarray, gso: np.ndarray) -> np.ndarray:
        """All robots of one team at once: ``(N, 100, 100)``, ``(N, N)`` → float32 ``(N, 2)``."""
        return self(self.maps_tensor(occupancy), gso_to_edge_index(gso)).numpy().astype(np.float32)

    @torch.no_grad()
    def act_decentralized(self, occupancy: np.ndarray, gso: np.ndarray) -> np.ndarray:
        """What runs on the robots (Algorithm 2): each robot encodes its own map, sends its feature to
        its Gabriel neighbours only, sums (or averages) what it receives (eq. 5), applies the shared
        filter bank and its own MLP. ``k`` hops = ``k`` rounds of exchange."""
        n = len(occupancy)
        neighbours = [np.flatnonzero(np.asarray(gso[i]) > 0.5) for i in range(n)]
        x = [
            self.encoder(self.maps_tensor(occupancy[i : i + 1]))[0] for i in range(n)
        ]  # on robot i
        z = [[xi] for xi in x]
        current = x
        for _ in range(self.gnn.k):
            outbox = current  # each robot broadcasts its latest signal to its neighbours
            current = [
                sum((outbox[j] for j in neighbours[i]), torch.zeros_like(outbox[i]))
                for i in range(n)
            ]
            if self.config.aggregation == "mean":
                current = [c / max(len(neighbours[i]), 1) for i, c in enumerate(current)]
            for i in range(n):
                z[i].append(current[i])
        actions = []
        for i in range(n):
            y = self.gnn.combine(z[i])
            actions.append(self.head(y))
        return torch.stack(actions).numpy().astype(np.float32)
