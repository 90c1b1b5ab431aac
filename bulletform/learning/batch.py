"""Mini-batches of whole-team snapshots for the learner: teams of any sizes stacked into one graph.

A batch of teams is one disconnected graph: the robots of all teams stacked (maps ``(ΣN, 1, H,
W)``), each team's Gabriel edges shifted by the number of robots before it, so the one-hop GNN
never mixes teams. Pure functions of numpy arrays, shared by the trainer and ``make bench``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from bulletform.policy.model import gso_to_edge_index

Team = tuple[np.ndarray, np.ndarray, np.ndarray]  # maps (N, H, W), gso (N, N), actions (N, 2)


@dataclass
class TeamBatch:
    maps: torch.Tensor
    """float32 ``(ΣN, 1, H, W)``, the teams' maps one after the other"""
    edge_index: torch.Tensor
    """``(2, Σ 2|E|)``, node ids into ``maps``"""
    target: torch.Tensor
    """float32 ``(ΣN, 2)``, the expert's wheel speeds"""
    mobile: torch.Tensor
    """bool ``(ΣN,)``, robots whose actions enter the loss (landmarks do not)"""


def mirror_team(team: Team) -> Team:
    """A team reflected left-right: every map's columns reversed (body-frame y → −y) and the two
    wheel speeds swapped; its Gabriel graph is unchanged (``dagger.mirrored`` for stacked teams)."""
    maps, gso, act = team
    return maps[..., ::-1], gso, act[..., ::-1]


def team_batch(teams: list[Team], mobile: list[np.ndarray] | np.ndarray) -> TeamBatch:
    """Stack ``teams`` (any sizes) into one :class:`TeamBatch`; ``mobile`` is each team's mask of
    mobile robots, or one mask for teams that all have its size."""
    one = isinstance(mobile, np.ndarray) and mobile.ndim == 1
    masks = [mobile] * len(teams) if one else list(mobile)
    sizes = [len(t[0]) for t in teams]
    for n, m in zip(sizes, masks, strict=True):
        if len(m) != n:
            raise ValueError(f"a team of {n} robots with a mobile mask of {len(m)}")
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int)
    maps = np.concatenate([t[0] for t in teams]).astype(np.float32)
    edges = [gso_to_edge_index(t[1], int(o)) for t, o in zip(teams, offsets, strict=True)]
    return TeamBatch(
        maps=torch.from_numpy(maps[:, None]),
        edge_index=torch.cat(edges, dim=1),
        target=torch.from_numpy(np.concatenate([t[2] for t in teams]).astype(np.float32)),
        mobile=torch.from_numpy(np.concatenate(masks).astype(bool)),
    )


def draw_records(
    rng: np.random.Generator,
    count: int,
    team_size: Callable[[np.ndarray], np.ndarray],
    mobile_of: Callable[[int], int],
    batch_size: int,
) -> np.ndarray:
    """Record indices of one mixed-size mini-batch, sorted: records drawn uniformly from
    ``[0, count)`` until their mobile robots number at least ``batch_size``. ``team_size`` maps
    indices to team sizes, ``mobile_of(n)`` is the number of mobile robots of a team of ``n``."""
    idx, robots = [], 0
    while robots < batch_size:
        i = int(rng.integers(0, count))
        idx.append(i)
        robots += mobile_of(int(team_size(np.array([i]))[0]))
    return np.sort(np.asarray(idx, dtype=np.int64))


def draw_one_size(
    rng: np.random.Generator, team_sizes: tuple[int, ...], records_of: dict[int, np.ndarray],
    batch_size: int,
) -> np.ndarray:  # fmt: skip
    """Record indices of a mini-batch of one team size, sorted: an entry of ``team_sizes`` drawn
    uniformly (repeats weight a size; sizes with no records yet are skipped), then
    ``ceil(batch_size / size)`` records of that size drawn uniformly (with replacement) from
    ``records_of[size]``. Every size then gets its share of the updates whatever its number of
    records or of robots per record."""
    present = [n for n in team_sizes if len(records_of.get(n, ())) > 0]
    if not present:
        raise ValueError(f"no records of any team size in {sorted(set(team_sizes))}")
    n = present[int(rng.integers(len(present)))]
    pool = np.asarray(records_of[n], dtype=np.int64)
    picks = rng.integers(0, len(pool), -(-batch_size // n))
    return np.sort(pool[picks])
