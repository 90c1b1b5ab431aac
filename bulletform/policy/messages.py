"""The policy under impaired communication: each robot aggregates the latest message it holds
from each Gabriel neighbour, however old (``obs["message_age"]``, :class:`~bulletform.impairments.Channel`).

With every age 0 and every link delivered this is the one-hop aggregation GNN exactly (eq. 5).
Two implementations that must agree: :func:`aggregate_held` (one gather and scatter for the
team) and :class:`Mailboxes` (each robot's own mailbox, filled as messages arrive, as on the
robots). One hop only: a k-hop network's later rounds would need the neighbours' stale
aggregates too.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch
from torch import Tensor


def aggregate_held(
    history: list[Tensor], message_age: np.ndarray, gso: np.ndarray, aggregation: str
) -> Tensor:
    """``(N, F)``: for each robot i the sum (``"add"``) or mean (``"mean"``) over its Gabriel
    neighbours j it holds a message from (``message_age[i, j] >= 0``) of ``history[age][j]``,
    the feature j sent ``age`` steps ago (``history[0]`` = now)."""
    i, j = np.nonzero((np.asarray(gso) > 0.5) & (np.asarray(message_age) >= 0))
    age = np.asarray(message_age)[i, j]
    if len(age) and age.max() >= len(history):
        raise ValueError(
            f"a message {age.max()} steps old but only {len(history)} steps of features kept: "
            "call reset() at the start of every episode"
        )
    n, f = history[0].shape
    feats = torch.stack(list(history))
    out = torch.zeros(n, f, dtype=history[0].dtype)
    if len(i):
        ti = torch.from_numpy(i)
        out.index_add_(0, ti, feats[torch.from_numpy(age), torch.from_numpy(j)])
        if aggregation == "mean":
            count = torch.zeros(n, dtype=out.dtype).index_add_(0, ti, torch.ones(len(i)))
            out = out / count.clamp(min=1.0)[:, None]
    return out


class Mailboxes:
    """Each robot's outbox of what it sent (by step) and its mailbox of the newest message it
    got from each sender; ``aggregate`` is robot i's eq. (5) over what its mailbox holds."""

    def __init__(self, num_robots: int, max_age: int):
        self.n = num_robots
        self.outbox: list[deque[tuple[int, Tensor]]] = [
            deque(maxlen=max_age + 1) for _ in range(num_robots)
        ]  # (step, feature)
        self.mailbox: list[dict[int, tuple[int, Tensor]]] = [{} for _ in range(num_robots)]

    def send(self, step: int, features: list[Tensor]) -> None:
        for j, x in enumerate(features):
            self.outbox[j].append((step, x))

    def receive(self, step: int, message_age: np.ndarray) -> None:
        """Robot i takes from the link what ``message_age`` says arrived (newer than it holds)."""
        for i in range(self.n):
            for j in np.flatnonzero(np.asarray(message_age[i]) >= 0).tolist():
                sent = step - int(message_age[i, j])
                if self.mailbox[i].get(j, (-1,))[0] != sent:
                    self.mailbox[i][j] = (sent, dict(self.outbox[j])[sent])

    def aggregate(self, i: int, neighbours: np.ndarray, message_age: np.ndarray, aggregation: str):
        """Robot i's sum or mean over its neighbours whose message it holds and has not dropped."""
        held = [self.mailbox[i][j][1] for j in neighbours if message_age[i, j] >= 0]
        if not held:
            return None
        total = torch.stack(held).sum(0)
        return total / len(held) if aggregation == "mean" else total
