"""The CNN's middle blocks at inference, computed from what differs from an empty map.

A convolution is linear: ``conv(x) = conv(bg) + conv(x - bg)``, with ``bg`` the block's input
for an all-empty map (the *background*, the same for every map of a batch). An occupancy map
is mostly empty, so ``x - bg`` is zero at most cells; :class:`ScatterBlocks` multiplies only its
non-zero cells by the filter bank (one matrix product per block) and adds each of the nine taps
into the output cell it reaches. Between blocks the activations stay sparse (background +
values at the cells that differ), so the work grows with the occupied cells, not the map's
area. Rounding differs from the dense convolution's (another order of the same sums); the
actions equal the plain network's within 1e-4 (``tests/test_scatter_blocks.py``).
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit
from torch import nn

MAX_DIFFERING_SHARE = 0.5  # inputs with more differing cells than this run the dense blocks
CHUNK_ROWS = 512  # differing cells multiplied by the filter bank at a time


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
    return len(block) == 3 or is_max_pool_2(block[2])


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


class ScatterBlocks(nn.Module):
    """``encoder.blocks`` (batch-norm folded, :func:`~bulletform.policy.fast.fused_copy`) with
    the run of :func:`tileable` blocks after the first computed by
    scattering the filter taps of the cells that differ from the background.

    The other blocks run as they are. Inputs with autograd or autocast on, not float32 on the
    CPU, with an odd side before a pooling block, or with more than ``MAX_DIFFERING_SHARE`` of
    their cells differing, run the plain blocks. The weights must not change after the first
    call (the backgrounds are cached per input shape).
    """

    def __init__(self, blocks: nn.Sequential):
        super().__init__()
        self.blocks = blocks
        run = []
        for k in range(1, len(blocks)):
            if not tileable(blocks[k]):
                break
            run.append(k)
        self.scattered = run  # consecutive block indices, starting at 1
        self._taps = [self._tap_matrix(blocks[k][0]) for k in run]
        self._backgrounds: dict[tuple, list] = {}
        self.scatter_calls = 0  # calls that took the scatter path (tests, profiling)

    def __getitem__(self, k: int) -> nn.Module:
        return self.blocks[k]

    @staticmethod
    def _tap_matrix(conv: nn.Conv2d) -> torch.Tensor:
        """``(C_in, 9 C_out)``: column ``(dy * 3 + dx) * C_out + o`` is weight ``[o, :, dy, dx]``."""
        w = conv.weight.detach()
        return w.permute(1, 2, 3, 0).reshape(conv.in_channels, 9 * conv.out_channels).contiguous()

    def plain(self, x: torch.Tensor) -> torch.Tensor:
        """The wrapped blocks, every cell convolved."""
        return self.blocks(x)

    def _background(self, shape: tuple) -> list | None:
        """Per scattered block: its input for an empty map ``(H, W, C_in)``, its convolution with
        bias ``(H, W, C_out)`` (before pooling and ReLU) and its output ``(H', W', C_out)``; None
        if a pooling block's input has an odd side."""
        if shape not in self._backgrounds:
            h = torch.zeros((1, *shape[1:]))
            h = self.blocks[0](h)
            out = []
            for k in self.scattered:
                block = self.blocks[k]
                _, _, hh, ww = h.shape
                if len(block) == 4 and (hh % 2 or ww % 2):
                    out = None
                    break
                pre = block[0](h)
                nxt = block(h)
                nhwc = lambda t: t[0].permute(1, 2, 0).contiguous().numpy()  # noqa: E731
                out.append((nhwc(h), nhwc(pre), nhwc(nxt)))
                h = nxt
            self._backgrounds[shape] = out
        return self._backgrounds[shape]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if (
            not self.scattered
            or torch.is_grad_enabled()
            or torch.is_autocast_enabled("cpu")
            or x.dtype != torch.float32
            or x.device.type != "cpu"
        ):
            return self.plain(x)
        backgrounds = self._background(tuple(x.shape))
        if backgrounds is None:
            return self.plain(x)
        h = self.blocks[0](x)
        b = h.shape[0]
        xn = h.permute(0, 2, 3, 1).contiguous().numpy()  # (B, H, W, C)
        cells, rows = _differing(xn, backgrounds[0][0])
        if len(cells) > MAX_DIFFERING_SHARE * xn.shape[0] * xn.shape[1] * xn.shape[2]:
            for block in self.blocks[1:]:
                h = block(h)
            return h
        self.scatter_calls += 1
        for n, k in enumerate(self.scattered):
            bg_in, bg_pre, bg_out = backgrounds[n]
            hh, ww = bg_in.shape[:2]
            index, busy = _dilated(cells, b, hh, ww)
            acc = _background_rows(busy, bg_pre)
            rows_t = torch.from_numpy(rows)
            for a in range(0, len(rows), CHUNK_ROWS):  # products kept small enough for the cache
                contrib = (rows_t[a : a + CHUNK_ROWS] @ self._taps[n]).numpy()  # (rows, 9 C_out)
                _scatter_taps(contrib, cells[a : a + CHUNK_ROWS], index, acc, hh, ww)
            if len(self.blocks[k]) == 4:
                cells, values = _pool_relu(acc, index, busy, bg_pre)
            else:
                cells, values = busy, np.maximum(acc, 0.0)
            if n + 1 < len(self.scattered):
                cells, rows = _delta(cells, values, bg_out)
        dense = np.empty((b, *bg_out.shape), dtype=np.float32)  # (B, H', W', C)
        dense[:] = bg_out
        _put(cells, values, dense)
        h = torch.from_numpy(dense).permute(0, 3, 1, 2)
        for block in self.blocks[self.scattered[-1] + 1 :]:
            h = block(h)
        return h


@njit(cache=True)
def _cells_of(flags):
    """The True cells of ``flags (B, H, W)`` in row-major order, ``(n, 3)`` (map, row, column)."""
    b, h, w = flags.shape
    n = 0
    for r in range(b):
        for i in range(h):
            for j in range(w):
                n += flags[r, i, j]
    cells = np.empty((n, 3), dtype=np.int64)
    k = 0
    for r in range(b):
        for i in range(h):
            for j in range(w):
                if flags[r, i, j]:
                    cells[k, 0], cells[k, 1], cells[k, 2] = r, i, j
                    k += 1
    return cells


@njit(cache=True)
def _differing(x, bg):
    """Cells ``(n, 3)`` (map, row, column) where ``x (B, H, W, C)`` differs from ``bg (H, W, C)``
    and ``x - bg`` there ``(n, C)``."""
    b, h, w, c = x.shape
    flags = np.zeros((b, h, w), dtype=np.bool_)
    for r in range(b):
        for i in range(h):
            for j in range(w):
                differs = False
                for ch in range(c):
                    differs |= x[r, i, j, ch] != bg[i, j, ch]
                flags[r, i, j] = differs
    cells = _cells_of(flags)
    rows = np.empty((len(cells), c), dtype=np.float32)
    for k in range(len(cells)):
        r, i, j = cells[k, 0], cells[k, 1], cells[k, 2]
        for ch in range(c):
            rows[k, ch] = x[r, i, j, ch] - bg[i, j, ch]
    return cells, rows


@njit(cache=True)
def _delta(cells, values, bg):
    """Of sparse activations ``values (n, C)`` at ``cells``: the cells that differ from
    ``bg (H, W, C)`` and the differences."""
    n, c = values.shape
    keep = np.zeros(n, dtype=np.bool_)
    m = 0
    for k in range(n):
        i, j = cells[k, 1], cells[k, 2]
        differs = False
        for ch in range(c):
            differs |= values[k, ch] != bg[i, j, ch]
        keep[k] = differs
        m += differs
    out_cells = np.empty((m, 3), dtype=np.int64)
    rows = np.empty((m, c), dtype=np.float32)
    q = 0
    for k in range(n):
        if keep[k]:
            i, j = cells[k, 1], cells[k, 2]
            out_cells[q] = cells[k]
            for ch in range(c):
                rows[q, ch] = values[k, ch] - bg[i, j, ch]
            q += 1
    return out_cells, rows


@njit(cache=True)
def _dilated(cells, b, h, w):
    """An index ``(B, H, W)`` of each cell within one step (3x3) of ``cells`` (-1 elsewhere)
    and those cells in row-major order ``(m, 3)``, the index's rows."""
    flags = np.zeros((b, h, w), dtype=np.bool_)
    for k in range(len(cells)):
        r, i, j = cells[k, 0], cells[k, 1], cells[k, 2]
        for ii in range(max(i - 1, 0), min(i + 2, h)):
            for jj in range(max(j - 1, 0), min(j + 2, w)):
                flags[r, ii, jj] = True
    busy = _cells_of(flags)
    index = np.full((b, h, w), -1, dtype=np.int64)
    for q in range(len(busy)):
        index[busy[q, 0], busy[q, 1], busy[q, 2]] = q
    return index, busy


@njit(cache=True)
def _background_rows(busy, bg_pre):
    """``bg_pre (H, W, C)`` at the ``busy`` cells ``(m, 3)``: ``(m, C)``."""
    c = bg_pre.shape[2]
    acc = np.empty((len(busy), c), dtype=np.float32)
    for q in range(len(busy)):
        i, j = busy[q, 1], busy[q, 2]
        for ch in range(c):
            acc[q, ch] = bg_pre[i, j, ch]
    return acc


@njit(cache=True)
def _scatter_taps(contrib, cells, index, acc, h, w):
    """Adds into ``acc (m, C_out)`` (rows as numbered by ``index (B, H, W)``), from each
    differing input cell of ``cells``, tap ``(dy, dx)`` of ``contrib (n, 9 C_out)`` at output
    cell ``(i + 1 - dy, j + 1 - dx)``: a cross-correlation with zero padding."""
    c = acc.shape[1]
    for k in range(len(cells)):
        r, i, j = cells[k, 0], cells[k, 1], cells[k, 2]
        for dy in range(3):
            oi = i + 1 - dy
            if oi < 0 or oi >= h:
                continue
            for dx in range(3):
                oj = j + 1 - dx
                if oj < 0 or oj >= w:
                    continue
                q = index[r, oi, oj]
                base = (dy * 3 + dx) * c
                for ch in range(c):
                    acc[q, ch] += contrib[k, base + ch]


@njit(cache=True)
def _pool_relu(acc, index, busy, bg_pre):
    """2x2 max-pool then ReLU of the convolution (``acc`` at ``busy``, ``bg_pre`` elsewhere) at
    the pooled cells holding a busy cell: their cells ``(p, 3)`` and values ``(p, C)``."""
    b = index.shape[0]
    h, w, c = bg_pre.shape
    seen = np.zeros((b, h // 2, w // 2), dtype=np.bool_)
    for q in range(len(busy)):
        seen[busy[q, 0], busy[q, 1] // 2, busy[q, 2] // 2] = True
    cells = _cells_of(seen)
    values = np.full((len(cells), c), -np.inf, dtype=np.float32)
    for k in range(len(cells)):
        r, i, j = cells[k, 0], cells[k, 1], cells[k, 2]
        for y in range(2 * i, 2 * i + 2):
            for x in range(2 * j, 2 * j + 2):
                q = index[r, y, x]
                for ch in range(c):
                    val = acc[q, ch] if q >= 0 else bg_pre[y, x, ch]
                    if val > values[k, ch]:
                        values[k, ch] = val
        for ch in range(c):
            if values[k, ch] < 0:
                values[k, ch] = 0.0
    return cells, values


@njit(cache=True)
def _put(cells, values, out):
    """Writes ``values (n, C)`` into ``out (B, H, W, C)`` at ``cells (n, 3)``."""
    for k in range(len(cells)):
        r, i, j = cells[k, 0], cells[k, 1], cells[k, 2]
        for ch in range(values.shape[1]):
            out[r, i, j, ch] = values[k, ch]
