"""One-hop (k-hop) aggregation GNN layer of paper section 3.2 as a PyG ``MessagePassing`` layer."""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch_geometric.nn import MessagePassing

AGGREGATIONS = ("add", "mean")  # eq. 5's sum over the neighbours (the paper's), or their mean


class AggregationGNN(MessagePassing):
    r"""Aggregation graph convolution (Gama et al., 2018; Jiang et al., formation-GNN paper, sec. 3.2).

    .. math::
        \mathbf{Z} = [\mathbf{X}, \mathbf{S}\mathbf{X}, \ldots, \mathbf{S}^k\mathbf{X}], \qquad
        \mathbf{y}_i = \sigma\big(\mathbf{h}^\top \mathbf{z}_i\big)
        = \sigma\Big(\sum_{m=0}^{k} \mathbf{h}_m^\top [\mathbf{S}^m \mathbf{X}]_i\Big)

    with :math:`[\mathbf{S}\mathbf{X}]_{if} = \sum_j S_{ij} X_{jf}` (eq. 5) and :math:`\mathbf{S}` the
    0/1 Gabriel adjacency (no self loops, no normalisation) — the paper's GSO, ``aggr="add"``.
    ``aggr="mean"`` uses the row-normalised adjacency :math:`\mathbf{D}^{-1}\mathbf{S}` instead
    (the mean of the neighbours' features; zero for a robot with none), so a robot with more
    neighbours than any seen in training gets an input of the same scale.

    Args:
        in_channels (int): F, size of each robot's feature :math:`\mathbf{x}_i`.
        out_channels (int): G, size of :math:`\mathbf{y}_i`.
        k (int, optional): number of hops (default ``1``, the paper's).
        bias (bool, optional): add a learnable bias inside :math:`\sigma` (default ``True``).
        activation (nn.Module, optional): pointwise :math:`\sigma` (default ``ReLU``).
        aggr (str, optional): ``"add"`` (default, the paper's eq. 5) or ``"mean"``.

    Shapes:
        - **input:** features :math:`(N, F)`, ``edge_index`` :math:`(2, |E|)` (both directions of each
          undirected edge; messages flow ``edge_index[0] → edge_index[1]``)
        - **output:** :math:`(N, G)`
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        k: int = 1,
        bias: bool = True,
        activation: nn.Module | None = None,
        aggr: str = "add",
    ):
        if aggr not in AGGREGATIONS:
            raise ValueError(f"aggr must be one of {AGGREGATIONS}, got {aggr!r}")
        super().__init__(aggr=aggr)
        if k < 0:
            raise ValueError(f"k must be >= 0, got {k}")
        self.in_channels, self.out_channels, self.k = in_channels, out_channels, k
        self.lin = nn.Linear(in_channels * (k + 1), out_channels, bias=bias)  # the filter bank h
        self.activation = activation if activation is not None else nn.ReLU()
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.lin.reset_parameters()

    def forward(self, x: Tensor, edge_index: Tensor) -> Tensor:
        z = [x]
        for _ in range(self.k):
            z.append(self.propagate(edge_index, x=z[-1]))
        return self.combine(z)

    def combine(self, z: list[Tensor]) -> Tensor:
        """The filter bank and activation on a robot's (or a batch's) shifted features
        ``[x, Sx, ..., S^k x]``, each ``(..., F)``: ``σ(h^T z)``. Every inference path (batched,
        decentralised, held messages) ends here."""
        return self.activation(self.lin(torch.cat(z, dim=-1)))

    def message(self, x_j: Tensor) -> Tensor:
        return x_j

    def __repr__(self) -> str:
        return (
            f"{self.__class__.__name__}({self.in_channels}, {self.out_channels}, k={self.k}, "
            f"aggr={self.aggr!r})"
        )
