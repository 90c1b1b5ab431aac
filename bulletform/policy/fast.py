"""Fast inference for :class:`~bulletform.policy.model.FormationPolicy` with the same outputs.

fp32 path: batch-norm folded into the preceding convolutions (exact algebra, rounding only),
max-pool before ReLU where a block has both (bit-identical), the first block of 0/1 maps by
table lookup (:class:`BinaryMapBlock`, bit-identical), the next two blocks from the cells where
the maps differ from an empty one (:class:`ScatterBlocks`: the same sums in another order),
channels-last memory format and ``torch.inference_mode``; outputs equal eager within 1e-4.
``bf16=True`` additionally runs under bfloat16 autocast (faster on CPUs with AMX/AVX-512 bf16;
its action error against fp32 is measured by ``make bench``).
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from torch import nn

from bulletform.policy.binary_map import BinaryMapBlock
from bulletform.policy.model import FormationPolicy, gso_to_edge_index
from bulletform.policy.scatter_blocks import ScatterBlocks


def fold_batchnorm(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> nn.Conv2d:
    """A convolution equal to ``bn(conv(x))`` in eval mode."""
    fused = copy.deepcopy(conv)
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    fused.weight = nn.Parameter(conv.weight * scale[:, None, None, None])
    bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.running_mean)
    fused.bias = nn.Parameter((bias - bn.running_mean) * scale + bn.bias)
    return fused


def fused_copy(model: FormationPolicy, pool_first: bool = True) -> FormationPolicy:
    """A copy of ``model`` with every Conv→BN pair folded (BN replaced by identity).

    ``pool_first``: blocks ending ReLU → max-pool run max-pool → ReLU instead, on a tensor a
    quarter the size in blocks 1 and 3. The two orders give bit-identical results: ReLU is
    monotone, so ``max(relu(a), relu(b)) == relu(max(a, b))`` exactly in floating point (and a
    padded window always holds its centre, so the padding never wins).
    """
    m = copy.deepcopy(model).eval()
    for block in m.encoder.blocks:
        conv, bn = block[0], block[1]
        block[0] = fold_batchnorm(conv, bn)
        block[1] = nn.Identity()
        if pool_first and len(block) == 4:
            block[2], block[3] = block[3], block[2]
    return m


class FastPolicy:
    def __init__(self, model: FormationPolicy, bf16: bool = False):
        self.model = fused_copy(model).to(memory_format=torch.channels_last)
        for p in self.model.parameters():
            p.requires_grad_(False)
        blocks = self.model.encoder.blocks
        if not bf16:
            if BinaryMapBlock.fits(blocks[0]):
                blocks[0] = BinaryMapBlock(blocks[0])
            self.model.encoder.blocks = ScatterBlocks(blocks)
        self.bf16 = bf16

    def act(self, occupancy: np.ndarray, gso: np.ndarray) -> np.ndarray:
        x = FormationPolicy.maps_tensor(occupancy).contiguous(memory_format=torch.channels_last)
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16):
            out = self.model(x, gso_to_edge_index(gso))
        return out.float().numpy().astype(np.float32)
