"""CNN encoder of paper Table 1: occupancy map (1, 100, 100) → feature x_i ∈ R^F (F = 128).

Block (conv 3x3 → BatchNorm → ReLU [→ max-pool]) output sizes, matching Table 1:

| block | out | how |
|---|---|---|
| 1 conv + max-pool | (32, 50, 50) | conv pad 1, pool 2 |
| 2 conv | (32, 50, 50) | conv pad 1 |
| 3 conv + max-pool | (64, 25, 25) | conv pad 1, pool 2 |
| 4 conv | (128, 12, 12) | conv stride 2, no padding: 25 → 12 |
| 5 conv + max-pool | (128, 12, 12) | conv pad 1, pool 3 stride 1 pad 1 (size-preserving) |
| compression | 18432 → 128 | flatten, linear, ReLU |

Table 1 lists block 4's input as (64, 24, 24) although block 3 outputs (64, 25, 25); we keep
every other size and let block 4 take 25 → 12 with a stride-2 valid convolution
(floor((25 - 3) / 2) + 1 = 12), which is what (64, 24, 24) → (128, 12, 12) also implies.
"""

from __future__ import annotations

import torch
from torch import nn

FLAT_FEATURES = 128 * 12 * 12  # 18432, Table 1


def _block(
    c_in: int, c_out: int, stride: int = 1, padding: int = 1, pool: nn.Module | None = None
) -> nn.Sequential:
    layers: list[nn.Module] = [
        nn.Conv2d(c_in, c_out, 3, stride, padding, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    ]
    if pool is not None:
        layers.append(pool)
    return nn.Sequential(*layers)


class OccupancyEncoder(nn.Module):
    """Maps ``(B, 1, 100, 100)`` occupancy maps (0/1 floats) to ``(B, features)`` features."""

    def __init__(self, features: int = 128):
        super().__init__()
        self.blocks = nn.Sequential(
            _block(1, 32, pool=nn.MaxPool2d(2)),
            _block(32, 32),
            _block(32, 64, pool=nn.MaxPool2d(2)),
            _block(64, 128, stride=2, padding=0),
            _block(128, 128, pool=nn.MaxPool2d(3, stride=1, padding=1)),
        )
        self.compress = nn.Sequential(
            nn.Flatten(), nn.Linear(FLAT_FEATURES, features), nn.ReLU(inplace=True)
        )

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        return self.compress(self.blocks(maps))
