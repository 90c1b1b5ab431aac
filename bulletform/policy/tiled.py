"""The CNN's middle blocks computed only where a map differs from an empty one, to the last bit.

An occupancy map is mostly empty, and away from its occupied cells every block's input equals
what the same block sees for an all-empty map. :class:`TiledBlocks` runs the blocks once on an
empty batch of each shape (the *background*), then convolves only the output tiles whose
receptive field differs from it and copies the background everywhere else.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from numba import njit
from torch import nn

TILE = 4  # output tile side (cells) of a tiled block: even, so 2x2 pooling windows stay whole
MAX_BUSY_SHARE = 0.35  # above this share of tiles to convolve a block convolves the whole map


def tileable(block: nn.Module) -> bool:
    """Whether ``block`` is conv 3x3 (stride 1, pad 1) → Identity (batch-norm folded away,
    :func:`~bulletform.policy.fast.fused_copy`) → [max-pool 2 →] ReLU."""
    if not isinstance(block, nn.Sequential) or len(block) not in (3, 4):
        return False
    conv = block[0]
    if not (
        isinstance(conv, nn.Conv2d)
        and conv.groups == 1
        and conv.kernel_size == (3, 3)
        and conv.stride == (1, 1)
        and conv.padding == (1, 1)
        and conv.dilation == (1, 1)
        and conv.padding_mode == "zeros"
        and isinstance(block[1], nn.Identity)
        and isinstance(block[-1], nn.ReLU)
    ):
        return False
    if len(block) == 3:
        return True
    return is_max_pool_2(block[2])


def is_max_pool_2(pool: nn.Module) -> bool:
    """Whether ``pool`` is a plain 2x2 max-pool of stride 2 (no padding, dilation or ceil mode)."""
    return (
        isinstance(pool, nn.MaxPool2d)
        and pool.kernel_size in (2, (2, 2))
        and pool.stride in (2, (2, 2))
        and pool.padding in (0, (0, 0))
        and pool.dilation in (1, (1, 1))
        and not pool.ceil_mode
    )


def tile_origins(size: int, tile: int) -> np.ndarray:
    """First cells of the tiles that cover ``range(size)``: every ``tile`` cells, the last one
    moved back to end at ``size`` (tiles may overlap; they write equal values)."""
    starts = list(range(0, size - tile + 1, tile))
    if starts[-1] + tile < size:
        starts.append(size - tile)
    return np.array(starts, dtype=np.int64)


class TiledBlocks(nn.Module):
    """``encoder.blocks`` with each :func:`tileable` block (after the first) computed by tiles.

    A tiled block's output is the background's, except in the ``TILE`` x ``TILE`` tiles whose
    3x3 receptive field (with the zero padding) holds a cell that differs from the background
    input; those are convolved, pooled and rectified as one batch of padding-free crops. The
    output at a cell depends only on its receptive field, so this equals the plain blocks if the
    convolution of a crop rounds as it does in the whole map: true of the oneDNN kernels here
    (``tests/test_tiled.py``), and checked once for each new input shape on its first input, after
    which a shape that did not reproduce always runs the plain blocks. Inputs with autograd or
    autocast on, or not float32 on the CPU, run the plain blocks too, and so does a block with
    more than ``MAX_BUSY_SHARE`` of its tiles to convolve (maps full of scattered cells). The blocks' weights must not
    change after the first call (the backgrounds are cached).
    """

    def __init__(self, blocks: nn.Sequential, tile: int = TILE):
        super().__init__()
        if tile < 2 or tile % 2:
            raise ValueError(f"tile must be an even number >= 2, got {tile}")
        self.blocks = blocks
        self.tile = tile
        self.tiled = [k for k, b in enumerate(blocks) if k > 0 and tileable(b)]
        self._backgrounds: dict[tuple, list[torch.Tensor]] = {}
        self._exact: dict[tuple, bool] = {}
        self.tiles_run = 0  # tiles convolved so far (profiling and tests)

    def __getitem__(self, k: int) -> nn.Module:
        return self.blocks[k]

    def plain(self, x: torch.Tensor) -> torch.Tensor:
        """The wrapped blocks, every cell convolved."""
        return self.blocks(x)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if (
            not self.tiled
            or torch.is_grad_enabled()
            or torch.is_autocast_enabled("cpu")
            or x.dtype != torch.float32
            or x.device.type != "cpu"
        ):
            return self.plain(x)
        key = tuple(x.shape)
        if self._exact.get(key) is False:
            return self.plain(x)
        background = self._background(key)
        if background is None:
            self._exact[key] = False
            return self.plain(x)
        h = x
        for k, block in enumerate(self.blocks):
            if k in self.tiled:
                h = self._tiled_block(block, h, background[k], background[k + 1])
            else:
                h = block(h)
        if key not in self._exact:  # first input of this shape: compare with the plain blocks
            want = self.plain(x)
            self._exact[key] = bool(torch.equal(h, want))
            if not self._exact[key]:
                return want
        return h

    def _background(self, key: tuple) -> list[torch.Tensor] | None:
        """Each block's input (and the last one's output) for an empty batch of this shape:
        ``(1, H, W, C)`` contiguous images (batch element 0, channels last). None if some tiled block's input is too small
        to tile or, with pooling, has an odd side."""
        if key not in self._backgrounds:
            images = [torch.zeros(key).contiguous(memory_format=torch.channels_last)]
            for block in self.blocks:
                images.append(block(images[-1]))
            for k in self.tiled:
                _, _, h, w = images[k].shape
                pooled = len(self.blocks[k]) == 4
                if min(h, w) < self.tile or (pooled and (h % 2 or w % 2)):
                    self._backgrounds[key] = None
                    break
            else:
                self._backgrounds[key] = [im[:1].permute(0, 2, 3, 1).contiguous() for im in images]
        return self._backgrounds[key]

    def _tiled_block(
        self, block: nn.Sequential, x: torch.Tensor, bg_in: torch.Tensor, bg_out: torch.Tensor
    ) -> torch.Tensor:
        t = self.tile
        b, c, h, w = x.shape
        xn = x.permute(0, 2, 3, 1).contiguous().numpy()  # (B, H, W, C); a view if channels-last
        ys, xs = tile_origins(h, t), tile_origins(w, t)
        todo = _busy_tiles(xn, bg_in[0].numpy(), ys, xs, t)
        if len(todo) > MAX_BUSY_SHARE * b * len(ys) * len(xs):
            return block(x)  # crops (with their halos) would cost more than the whole map
        out = bg_out.repeat(b, 1, 1, 1)  # (B, Ho, Wo, C_out), a copy
        self.tiles_run += len(todo)
        if len(todo):
            crops = torch.from_numpy(_gather(xn, todo, t)).permute(0, 3, 1, 2)  # (T, C, t+2, t+2)
            conv = block[0]
            y = F.conv2d(crops, conv.weight, conv.bias)
            if len(block) == 4:
                y = block[2](y)
            y = block[-1](y).permute(0, 2, 3, 1).contiguous()  # (T, t/s, t/s, C_out), s the pool
            _scatter(y.numpy(), todo, t // y.shape[1], out.numpy())
        return out.permute(0, 3, 1, 2)  # (B, C_out, Ho, Wo), channels-last strides


@njit(cache=True)
def _busy_tiles(x, bg, ys, xs, t):
    """``(T, 3)`` int64 rows ``(batch, y, x)``: origins of the output tiles whose receptive field
    (input rows ``y - 1 .. y + t``, likewise columns) holds a cell of ``x (B, H, W, C)`` that
    differs from ``bg (H, W, C)``."""
    b, h, w, c = x.shape
    busy = np.zeros((b, len(ys), len(xs)), dtype=np.bool_)
    for r in range(b):
        for i in range(h):
            for j in range(w):
                differs = False
                for ch in range(c):  # no early exit: this loop vectorises
                    differs |= x[r, i, j, ch] != bg[i, j, ch]
                if not differs:
                    continue
                for u in range(len(ys)):
                    if ys[u] - 1 <= i <= ys[u] + t:
                        for v in range(len(xs)):
                            if xs[v] - 1 <= j <= xs[v] + t:
                                busy[r, u, v] = True
    n = 0
    for flag in busy.ravel():
        n += flag
    out = np.empty((n, 3), dtype=np.int64)
    k = 0
    for r in range(b):
        for u in range(len(ys)):
            for v in range(len(xs)):
                if busy[r, u, v]:
                    out[k, 0], out[k, 1], out[k, 2] = r, ys[u], xs[v]
                    k += 1
    return out


@njit(cache=True)
def _gather(x, todo, t):
    """``(T, t + 2, t + 2, C)`` crops of ``x (B, H, W, C)`` around the tiles, zero outside it
    (the convolution's padding)."""
    b, h, w, c = x.shape
    crops = np.zeros((len(todo), t + 2, t + 2, c), dtype=x.dtype)
    for k in range(len(todo)):
        r, y, x0 = todo[k, 0], todo[k, 1], todo[k, 2]
        for i in range(t + 2):
            yy = y + i - 1
            if 0 <= yy < h:
                for j in range(t + 2):
                    xx = x0 + j - 1
                    if 0 <= xx < w:
                        for ch in range(c):
                            crops[k, i, j, ch] = x[r, yy, xx, ch]
    return crops


@njit(cache=True)
def _scatter(y, todo, scale, out):
    """Writes the tiles' outputs ``y (T, s, s, C)`` into ``out (B, Ho, Wo, C)`` at their origins
    divided by ``scale`` (the pooling)."""
    side, c = y.shape[1], y.shape[3]
    for k in range(len(todo)):
        r, oy, ox = todo[k, 0], todo[k, 1] // scale, todo[k, 2] // scale
        for i in range(side):
            for j in range(side):
                for ch in range(c):
                    out[r, oy + i, ox + j, ch] = y[k, i, j, ch]
