"""Top-down ``rgb_array`` images from pybullet's own (tiny) renderer, with Gabriel edges drawn on top."""

from __future__ import annotations

import numpy as np
import pybullet as p


def _view(center: np.ndarray, half_width: float):
    view = p.computeViewMatrix([center[0], center[1], 30.0], [center[0], center[1], 0.0], [0, 1, 0])
    fov = 2 * np.degrees(np.arctan(half_width / 30.0))
    proj = p.computeProjectionMatrixFOV(fov, 1.0, 1.0, 100.0)
    return view, proj


def top_down_image(
    client: int, positions: np.ndarray, edges: np.ndarray, size: int = 480
) -> np.ndarray:
    """``uint8 (size, size, 3)`` image centred on the team, edges in black."""
    center = positions.mean(axis=0)
    half = max(6.0, float(np.max(np.abs(positions - center))) + 1.5)
    view, proj = _view(center, half)
    _, _, rgba, _, _ = p.getCameraImage(
        size, size, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=client
    )
    img = np.asarray(rgba, dtype=np.uint8).reshape(size, size, 4)[..., :3].copy()

    def to_px(q):  # world xy -> pixel (col, row); camera looks down with +y up
        col = (q[..., 0] - center[0]) / half * (size / 2) + size / 2
        row = size / 2 - (q[..., 1] - center[1]) / half * (size / 2)
        return col, row

    for i, j in edges:
        c0, r0 = to_px(positions[i])
        c1, r1 = to_px(positions[j])
        t = np.linspace(0, 1, int(max(abs(c1 - c0), abs(r1 - r0))) + 2)
        cc = np.clip(np.round(c0 + t * (c1 - c0)).astype(int), 0, size - 1)
        rr = np.clip(np.round(r0 + t * (r1 - r0)).astype(int), 0, size - 1)
        img[rr, cc] = 0
    return img
