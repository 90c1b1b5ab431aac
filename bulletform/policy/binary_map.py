"""The CNN's first block on 0/1 occupancy maps by table lookup, to the last bit of the convolution.

On a 0/1 map every product in a 3x3 convolution is a weight or zero, so the output at a cell is
fixed by the 9-bit pattern of its neighbourhood; :class:`BinaryMapBlock` asks the convolution
for the 512 pattern outputs once and then only visits the pooling windows near occupied cells.
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit
from torch import nn

from bulletform.policy.scatter_blocks import tileable

MAX_OCCUPIED_SHARE = 0.05  # above this share of occupied cells the block convolves instead


class BinaryMapBlock(nn.Module):
    """Fused first block (conv 3x3 pad 1 → max-pool 2 → ReLU) of ``(B, 1, H, W)`` 0/1 maps.

    The 512 pattern outputs are computed by the wrapped convolution itself, once per input shape,
    on a synthetic batch of that shape holding every pattern: the kernel, and so its rounding, can
    differ with the batch size, but within one call the output is a function of the pattern.
    The block fills the output with the empty pattern's value and pools only windows next to an
    occupied cell. The result equals the wrapped block's to the last bit
    (``tests/test_binary_map.py``; each new shape is also checked once on a random batch).
    Inputs that are not 0/1, are fuller than ``MAX_OCCUPIED_SHARE``, too small to hold the 512
    patterns, not float32 on the CPU, or seen with autograd or autocast on go through the wrapped
    block. The wrapped convolution's weights must not change after the first call (the tables
    are cached).
    """

    def __init__(self, block: nn.Sequential):
        super().__init__()
        if not self.fits(block):
            raise ValueError(
                "BinaryMapBlock wraps conv 3x3 (1 input channel, stride 1, pad 1) → max-pool 2 → ReLU"
            )
        self.block = block
        self._tables: dict[tuple[int, int, int], np.ndarray] = {}

    @staticmethod
    def fits(block: nn.Module) -> bool:
        """Whether ``block`` is conv 3x3 (1 input channel, stride 1, pad 1) → Identity (batch-norm
        folded away, :func:`~bulletform.policy.fast.fused_copy`) → max-pool 2 → ReLU."""
        return tileable(block) and len(block) == 4 and block[0].in_channels == 1

    def table(self, b: int, h: int, w: int) -> np.ndarray | None:
        """``(512, C)`` float32: the convolution's output, in a ``(b, 1, h, w)`` call, at a cell
        whose neighbourhood has pattern ``k`` (bit ``3 * dy + dx`` set when the cell at row offset
        ``dy - 1`` and column offset ``dx - 1`` is occupied); None if, for this shape, the lookup
        did not reproduce the block on a random test batch (then the block always convolves)."""
        key = (b, h, w)
        if key not in self._tables:
            cols = w // 3
            k = torch.arange(512)
            top, left = 3 * (k // cols), 3 * (k % cols)  # pattern k fills its own 3x3 tile
            x = torch.zeros(b, 1, h, w)
            for bit in range(9):
                on = (k >> bit) & 1 == 1
                x[0, 0, top[on] + bit // 3, left[on] + bit % 3] = 1.0
            with torch.inference_mode():
                out = self.block[0](x.contiguous(memory_format=torch.channels_last))
            table = out[0, :, top + 1, left + 1].T.contiguous().numpy()
            self._tables[key] = table if self._reproduces(table, b, h, w) else None
        return self._tables[key]

    def _reproduces(self, table: np.ndarray, b: int, h: int, w: int) -> bool:
        """Whether the lookup equals the block on a random sparse batch of this shape (the
        tests prove it more widely; this guards kernels of other CPUs or torch versions)."""
        rng = np.random.default_rng(0)
        maps = (rng.random((b, h, w)) < 0.02).astype(np.float32)
        maps[:, [0, -1], ::3] = 1.0  # border cells, where the padding takes part
        maps[:, ::3, [0, -1]] = 1.0
        x = torch.from_numpy(maps).unsqueeze(1).contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            want = self.block(x)
        got = np.empty((b, h // 2, w // 2, table.shape[1]), np.float32)
        _pool_patterns(maps, table, got, maps.size)
        return bool(torch.equal(torch.from_numpy(got).permute(0, 3, 1, 2), want))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        if (
            torch.is_grad_enabled()
            or torch.is_autocast_enabled("cpu")
            or c != 1
            or (h // 3) * (w // 3) < 512
            or x.dtype != torch.float32
            or x.device.type != "cpu"
        ):
            return self.block(x)
        maps = x.detach().numpy()[:, 0]
        t = self.table(b, h, w)
        if t is None:
            return self.block(x)
        out = np.empty((b, h // 2, w // 2, t.shape[1]), dtype=np.float32)
        if not _pool_patterns(maps, t, out, int(MAX_OCCUPIED_SHARE * maps.size)):
            return self.block(x)  # not 0/1, or so full that the convolution is cheaper
        return torch.from_numpy(out).permute(0, 3, 1, 2)  # (B, C, H/2, W/2), channels-last strides


@njit(cache=True)
def _pool_patterns(maps, table, out, limit):
    """``out (B, H//2, W//2, C)`` = ReLU(2x2 max-pool of the pattern outputs ``table[code]``).
    False (``out`` not written) if an entry of ``maps`` is neither 0 nor 1 or more than ``limit``
    are 1."""
    b, h, w = maps.shape
    ph, pw, nc = out.shape[1], out.shape[2], out.shape[3]
    busy = np.zeros(b * ph * pw, dtype=np.bool_)
    todo = []
    occupied = 0
    for r in range(b):
        for y in range(h):
            for x in range(w):
                v = maps[r, y, x]
                if v != 0:  # its neighbours lie in windows (y -+ 1) // 2, (x -+ 1) // 2
                    occupied += 1
                    if v != 1 or occupied > limit:
                        return False
                    for i in range(max(y - 1, 0) // 2, min((y + 1) // 2, ph - 1) + 1):
                        for j in range(max(x - 1, 0) // 2, min((x + 1) // 2, pw - 1) + 1):
                            k = (r * ph + i) * pw + j
                            if not busy[k]:
                                busy[k] = True
                                todo.append(k)
    flat = out.reshape(b * ph * pw, nc)
    empty = np.maximum(table[0], np.float32(0.0))
    for k in range(b * ph * pw):  # windows away from occupied cells see the empty pattern only
        for ch in range(nc):
            flat[k, ch] = empty[ch]
    for k in todo:
        r, rest = divmod(k, ph * pw)
        i, j = divmod(rest, pw)
        for ch in range(nc):
            flat[k, ch] = 0.0  # ReLU: the max of the window's outputs and zero
        for y in range(2 * i, 2 * i + 2):
            for x in range(2 * j, 2 * j + 2):
                code = 0
                for bit in range(9):
                    yy, xx = y + bit // 3 - 1, x + bit % 3 - 1
                    if 0 <= yy < h and 0 <= xx < w and maps[r, yy, xx] != 0:
                        code |= 1 << bit
                for ch in range(nc):
                    if table[code, ch] > flat[k, ch]:
                        flat[k, ch] = table[code, ch]
    return True
