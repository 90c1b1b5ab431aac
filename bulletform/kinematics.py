"""Differential-drive kinematics of paper eqs. (1)-(2) and the look-ahead transform of eq. (8).

Pure numpy; all speeds in m/s, angles in radians.
"""

from __future__ import annotations

import numpy as np

from bulletform.constants import MAX_WHEEL_SPEED_MPS, WHEEL_SEPARATION_M


def unicycle_step(
    state: np.ndarray, wheel_speeds: np.ndarray, dt: float, l: float = WHEEL_SEPARATION_M
) -> np.ndarray:
    """One step of paper eq. (1): ``state (..., 3) = [x, y, theta]``, ``wheel_speeds (..., 2) = [u_L, u_R]`` m/s."""
    state = np.asarray(state, dtype=float)
    u = np.asarray(wheel_speeds, dtype=float)
    theta = state[..., 2]
    forward = 0.5 * (u[..., 0] + u[..., 1])
    out = state.copy()
    out[..., 0] += dt * forward * np.cos(theta)
    out[..., 1] += dt * forward * np.sin(theta)
    out[..., 2] += dt * (u[..., 1] - u[..., 0]) / l
    return out


def integrate(
    state: np.ndarray,
    wheel_speeds: np.ndarray,
    duration: float,
    dt: float = 1e-3,
    l: float = WHEEL_SEPARATION_M,
) -> np.ndarray:
    """Integrate eq. (1) with constant wheel speeds for ``duration`` s using steps of ``dt`` s."""
    steps = int(round(duration / dt))
    for _ in range(steps):
        state = unicycle_step(state, wheel_speeds, dt, l)
    return state


def lookahead_transform(
    velocity: np.ndarray,
    headings: np.ndarray,
    l: float = WHEEL_SEPARATION_M,
    c: float | None = None,
) -> np.ndarray:
    """Paper eq. (8): single-integrator velocity ``(N, 2)`` m/s → wheel speeds ``(N, 2)`` ``[u_L, u_R]`` m/s.

    The point ``c`` metres ahead of the axle then moves with exactly ``velocity``
    (default ``c = l/2``, the paper's choice).
    """
    c = l / 2 if c is None else c
    v = np.asarray(velocity, dtype=float)
    cos, sin = np.cos(headings), np.sin(headings)
    forward = cos * v[..., 0] + sin * v[..., 1]  # m/s along the heading
    turn_rate = (-sin * v[..., 0] + cos * v[..., 1]) / c  # rad/s
    return np.stack([forward - turn_rate * l / 2, forward + turn_rate * l / 2], axis=-1)


def lookahead_point(state: np.ndarray, c: float = WHEEL_SEPARATION_M / 2) -> np.ndarray:
    """World position ``(..., 2)`` of the point ``c`` m ahead of the axle of ``state (..., 3)``."""
    state = np.asarray(state, dtype=float)
    return state[..., :2] + c * np.stack([np.cos(state[..., 2]), np.sin(state[..., 2])], axis=-1)


def saturate_wheel_speeds(
    wheel_speeds: np.ndarray, max_speed: float = MAX_WHEEL_SPEED_MPS
) -> np.ndarray:
    """Scale each robot's ``[u_L, u_R]`` so that ``max(|u_L|, |u_R|) <= max_speed``, keeping their ratio."""
    u = np.asarray(wheel_speeds, dtype=float)
    peak = np.max(np.abs(u), axis=-1, keepdims=True)
    scale = np.where(peak > max_speed, max_speed / np.maximum(peak, 1e-12), 1.0)
    return u * scale


def forward_deadband(actions: np.ndarray, threshold: float) -> np.ndarray:
    """Zero the forward part of normalised wheel speeds ``(N, 2)`` ``[u_L, u_R]`` where it is small.

    Each robot's action splits into forward ``f = (u_L + u_R) / 2`` and turn ``w = (u_R - u_L) / 2``;
    where ``|f| < threshold`` (fraction of full scale) ``f`` becomes 0 and ``w`` is kept, so the
    robot turns on the spot instead of creeping. Other rows are returned unchanged. float32.
    """
    a = np.asarray(actions, dtype=np.float32)
    if threshold <= 0:
        return a
    f = 0.5 * (a[..., 0] + a[..., 1])
    small = np.abs(f) < threshold
    if not small.any():
        return a
    w = 0.5 * (a[..., 1] - a[..., 0])
    out = a.copy()
    out[small] = np.stack([-w[small], w[small]], axis=-1)
    return out
