"""The CNN's first three blocks in training mode, computed only where a map is not empty.

An occupancy map is almost all empty cells, and a convolution is linear: its output is the
output for the empty map (the *background*, the same for every map of a batch, so computed once
at batch size 1) plus the convolution of the difference, which is zero away from the occupied
cells. :class:`SparseBlocks` carries each block's activations as (background, values at the
cells whose receptive field holds an occupied cell), takes batch-norm's batch statistics over
all cells from those two parts, and lets autograd differentiate the same algebra, so the loss,
the gradients and the running statistics equal the plain blocks' up to floating-point rounding
(``tests/test_sparse_blocks.py``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from bulletform.policy.scatter_blocks import is_max_pool_2

MAX_OCCUPIED_SHARE = 0.05  # fuller maps run the plain blocks (the sparse path stops paying)


def _fits(block: nn.Module, pooled: bool) -> bool:
    """conv 3x3 (stride 1, pad 1, no bias) → BatchNorm2d (affine, momentum) → ReLU [→ max-pool 2]."""
    if not isinstance(block, nn.Sequential) or len(block) != (4 if pooled else 3):
        return False
    conv, bn, relu = block[0], block[1], block[2]
    ok = (
        isinstance(conv, nn.Conv2d)
        and conv.kernel_size == (3, 3)
        and conv.stride == (1, 1)
        and conv.padding == (1, 1)
        and conv.dilation == (1, 1)
        and conv.groups == 1
        and conv.bias is None
        and conv.padding_mode == "zeros"
        and isinstance(bn, nn.BatchNorm2d)
        and bn.affine
        and bn.track_running_stats
        and isinstance(bn.momentum, float)
        and isinstance(relu, nn.ReLU)
    )
    return ok and (not pooled or is_max_pool_2(block[3]))


class _Rows(torch.autograd.Function):
    """``table[index]`` for a 1-D ``index`` into the rows of a 2-D ``table``; the backward pass
    sums the gradient rows back with ``index_add`` (faster on the CPU than autograd's
    accumulating ``index_put``)."""

    @staticmethod
    def forward(ctx, table: Tensor, index: Tensor) -> Tensor:
        ctx.save_for_backward(index)
        ctx.rows = table.shape[0]
        return table.index_select(0, index)

    @staticmethod
    def backward(ctx, grad: Tensor):
        (index,) = ctx.saved_tensors
        out = grad.new_zeros(ctx.rows, grad.shape[1])
        return out.index_add_(0, index, grad), None


def _rows(table: Tensor, index: Tensor) -> Tensor:
    return _Rows.apply(table, index.reshape(-1))


def _dilate(mask: Tensor) -> Tensor:
    """``(B, H, W)`` bool → the cells with a True cell in their 3x3 neighbourhood."""
    return F.max_pool2d(mask[:, None].float(), 3, 1, 1)[:, 0] > 0


class _Sparse:
    """One block's activations: ``bg (H*W, C)`` (every map's value where it equals the empty
    map's) and ``values (n, C)`` at the cells ``cells (n, 3)`` = (map, row, column), which
    include every cell where some map differs from ``bg``."""

    def __init__(
        self,
        bg: Tensor,
        values: Tensor,
        cells: Tensor,
        shape: tuple[int, int, int],
        bg_is_zero: bool = False,
    ):
        self.bg, self.values, self.cells, self.shape = bg, values, cells, shape
        self.bg_is_zero = bg_is_zero  # ``bg`` is a constant zero (the input maps)

    def delta(self) -> Tensor:
        """``values`` minus the background at their cells."""
        _, _, w = self.shape
        return self.values - _rows(self.bg, self.cells[:, 1] * w + self.cells[:, 2])

    def dense(self) -> Tensor:
        """``(B, C, H, W)`` (channels-last strides): the background everywhere, ``values`` at
        ``cells``."""
        b, h, w = self.shape
        c = self.bg.shape[1]
        out = self.bg.expand(b, h * w, c).reshape(b * h * w, c)
        flat = (self.cells[:, 0] * h + self.cells[:, 1]) * w + self.cells[:, 2]
        out = out.index_put((flat,), self.values)
        return out.reshape(b, h, w, c).permute(0, 3, 1, 2)


def _conv_bn_relu(block: nn.Sequential, x: _Sparse, training: bool) -> _Sparse:
    """conv → batch-norm (batch statistics over all B*H*W cells) → ReLU [→ max-pool 2] of ``x``."""
    conv, bn = block[0], block[1]
    b, h, w = x.shape
    c_in, c_out = conv.in_channels, conv.out_channels
    # cells whose conv output can differ from the background's: next to a differing input cell
    mask = torch.zeros(b, h, w, dtype=torch.bool)
    mask[x.cells[:, 0], x.cells[:, 1], x.cells[:, 2]] = True
    active = _dilate(mask)
    cells = torch.nonzero(active)
    n = len(cells)
    # conv(bg + delta) = conv(bg) + conv(delta) (zero padding), conv(delta) at ``cells`` only
    padded = torch.zeros(b, h + 2, w + 2, c_in, dtype=x.values.dtype)
    padded = padded.index_put((x.cells[:, 0], x.cells[:, 1] + 1, x.cells[:, 2] + 1), x.delta())
    base = (cells[:, 0] * (h + 2) + cells[:, 1]) * (w + 2) + cells[:, 2]
    offsets = torch.tensor([dy * (w + 2) + dx for dy in range(3) for dx in range(3)])
    patches = _rows(padded.reshape(-1, c_in), base[:, None] + offsets[None, :]).reshape(n, 9 * c_in)
    weight = conv.weight.permute(2, 3, 1, 0).reshape(9 * c_in, c_out)  # rows (dy, dx, c)
    d = patches @ weight  # (n, c_out)
    if x.bg_is_zero:  # the first block: an empty map's convolution is zero (no bias)
        o_bg = torch.zeros(h * w, c_out)
    else:
        bg_img = x.bg.reshape(1, h, w, c_in).permute(0, 3, 1, 2)
        o_bg = F.conv2d(bg_img, conv.weight, padding=1)[0].permute(1, 2, 0).reshape(h * w, c_out)
    pos = cells[:, 1] * w + cells[:, 2]
    a = _rows(o_bg, pos)
    m = b * h * w  # batch-norm's statistics over every cell of every map
    mean = (b * o_bg.sum(0) + d.sum(0)) / m
    var = (b * ((o_bg - mean) ** 2).sum(0) + (d * (2 * (a - mean) + d)).sum(0)) / m
    if training:
        with torch.no_grad():
            bn.running_mean.mul_(1 - bn.momentum).add_(bn.momentum * mean)
            bn.running_var.mul_(1 - bn.momentum).add_(bn.momentum * var * m / (m - 1))
            bn.num_batches_tracked.add_(1)
    else:
        mean, var = bn.running_mean, bn.running_var
    scale = bn.weight / torch.sqrt(var + bn.eps)
    shift = bn.bias - mean * scale
    y_bg = o_bg * scale + shift
    y = (a + d) * scale + shift
    if len(block) == 3:
        return _Sparse(torch.relu(y_bg), torch.relu(y), cells, (b, h, w))
    # max-pool 2 before the ReLU: the same values and gradients (ReLU is monotone)
    bg_img = y_bg.reshape(1, h, w, c_out).permute(0, 3, 1, 2)
    pooled_bg = F.max_pool2d(bg_img, 2)[0].permute(1, 2, 0).reshape(-1, c_out)
    index = torch.full((b, h, w), -1, dtype=torch.long)
    index[cells[:, 0], cells[:, 1], cells[:, 2]] = torch.arange(n)
    windows = torch.nonzero(F.max_pool2d(active[:, None].float(), 2)[:, 0] > 0)
    ys = 2 * windows[:, 1:2] + torch.tensor([[0, 0, 1, 1]])  # the window's cells, row-major
    xs = 2 * windows[:, 2:3] + torch.tensor([[0, 1, 0, 1]])
    src = index[windows[:, 0:1], ys, xs]
    src = torch.where(src >= 0, src, n + ys * w + xs)  # a cell not computed is the background's
    values = _rows(torch.cat([y, y_bg]), src).reshape(-1, 4, c_out).max(dim=1).values
    return _Sparse(torch.relu(pooled_bg), torch.relu(values), windows, (b, h // 2, w // 2))


class SparseBlocks(nn.Module):
    """``encoder.blocks[:3]`` (conv-BN-ReLU-pool, conv-BN-ReLU, conv-BN-ReLU-pool) of 0/1 maps,
    computed from the background and the occupied cells' neighbourhoods.

    Holds no parameters of its own: it reads and trains the wrapped blocks' (their batch-norm
    running statistics are updated as ``nn.BatchNorm2d`` does), so an optimiser over the model
    trains the same tensors. Inputs fuller than ``MAX_OCCUPIED_SHARE`` run the plain blocks.
    """

    def __init__(self, blocks: nn.Sequential):
        super().__init__()
        if not self.fits(blocks):
            raise ValueError(
                "SparseBlocks wraps conv-BN-ReLU-pool, conv-BN-ReLU, conv-BN-ReLU-pool"
            )
        self.blocks = [blocks[0], blocks[1], blocks[2]]  # a list: not registered twice
        self.sparse_calls = 0  # calls that took the sparse path (tests, profiling)

    @staticmethod
    def fits(blocks: nn.Sequential) -> bool:
        return (
            len(blocks) >= 3
            and _fits(blocks[0], True)
            and _fits(blocks[1], False)
            and _fits(blocks[2], True)
            and blocks[0][0].in_channels == 1
        )

    def plain(self, maps: Tensor) -> Tensor:
        for block in self.blocks:
            maps = block(maps)
        return maps

    def forward(self, maps: Tensor) -> Tensor:
        """``(B, 1, H, W)`` float maps (H, W divisible by 4) → block 3's ``(B, C, H/4, W/4)``."""
        b, c, h, w = maps.shape
        training = self.blocks[0][1].training
        if (
            c != 1
            or h % 4
            or w % 4
            or maps.dtype != torch.float32
            or maps.device.type != "cpu"
            or maps.requires_grad
            or torch.is_autocast_enabled("cpu")
            or any(block[1].training != training for block in self.blocks)
        ):
            return self.plain(maps)
        cells = torch.nonzero(maps[:, 0] != 0)
        if len(cells) > MAX_OCCUPIED_SHARE * b * h * w:
            return self.plain(maps)
        self.sparse_calls += 1
        values = maps[cells[:, 0], 0, cells[:, 1], cells[:, 2]][:, None]
        x = _Sparse(torch.zeros(h * w, 1), values, cells, (b, h, w), bg_is_zero=True)
        for block in self.blocks:
            x = _conv_bn_relu(block, x, training)
        return x.dense()


class SparseTrainingForward:
    """``model(maps, edge_index)`` with ``encoder.blocks[:3]`` run by :class:`SparseBlocks`: the
    same outputs and parameter gradients (up to rounding), for the learner's training steps."""

    def __init__(self, model: nn.Module):
        self.model = model
        self.prefix = SparseBlocks(model.encoder.blocks)

    def features(self, maps: Tensor) -> Tensor:
        """``model.encoder(maps)``: each robot's CNN feature ``(B, F)``."""
        encoder = self.model.encoder
        h = self.prefix(maps)
        for block in encoder.blocks[3:]:
            h = block(h)
        return encoder.compress(h)

    def __call__(self, maps: Tensor, edge_index: Tensor) -> Tensor:
        return self.model.head(self.model.gnn(self.features(maps), edge_index))
