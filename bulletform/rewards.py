"""Rewards for learners (docs/design.md, "Rewards"). The team reward, every env's default, is
``-formation_error``; :func:`robot_rewards` is a per-robot option for policy-gradient learners."""

from __future__ import annotations

import numpy as np

from bulletform.constants import FOOTPRINT_RADIUS_M

REWARDS = ("team", "robot")
COLLISION_PENALTY = 1.0  # subtracted from a robot's reward at each step it touches another
CONTACT_M = 2 * FOOTPRINT_RADIUS_M  # centres closer than this: the footprints' circles overlap


def in_contact(positions: np.ndarray, present: np.ndarray | None = None) -> np.ndarray:
    """``(N,)`` bool: robot i's centre is within :data:`CONTACT_M` of another present robot's."""
    p = np.asarray(positions, dtype=float)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    if present is not None:
        d[~present] = np.inf
        d[:, ~present] = np.inf
    return d.min(axis=1, initial=np.inf) < CONTACT_M


def robot_rewards(task, positions, gabriel, landmark_mask, present=None) -> np.ndarray:
    """``float32 (N,)``: ``-task.robot_errors`` (robot i's incident target edges' mean error over
    the reference length) minus :data:`COLLISION_PENALTY` where it touches another robot; 0 for
    landmarks and robots out of the team."""
    r = -task.robot_errors(positions, gabriel) - COLLISION_PENALTY * in_contact(positions, present)
    r[np.asarray(landmark_mask, bool)] = 0.0
    if present is not None:
        r[~np.asarray(present, bool)] = 0.0
    return r.astype(np.float32)
