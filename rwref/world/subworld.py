"""A sub-world model w_i: L temporal blocks applied at every position of one scale (Eq. 18).

    z_{j,i} = Block_L( ... Block_1(x_{j,i}) ... )     for every position j of scale i

The frames layout (B, T, H, W, C) is viewed as (B, T, P, C) with P = H W positions
(a reshape, no copy) and the blocks run on all B P time series at once: everything in
a block but the attention acts per token, and the attention runs along axis 1 for
each (sample, position). Positions do not talk to each other here; spatial mixing
happens in the down/up convolutions (``scales.py``).

Backward: the blocks' backwards in reverse order.
Shapes: x (B, T, H, W, C) -> z (B, T, H, W, C).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from ..nn.module import Module, prefix_grads

from .block import TemporalBlock
from .layout import from_sequences, to_sequences

__all__ = ["SubWorldModel", "SubWorldCache"]


class SubWorldCache(NamedTuple):
    blocks: tuple            # one TemporalBlockCache per block
    shape: tuple             # (B, T, H, W, C)


class SubWorldModel(Module):
    """params: block0.*, block1.*, ... (``num_blocks`` TemporalBlocks)."""

    def __init__(self, rng: np.random.Generator, channels: int, heads: int, num_blocks: int,
                 ffn_mult: int = 4, kernel: str = "numba", dtype=np.float32):
        super().__init__()
        if num_blocks < 1:
            raise ValueError(f"SubWorldModel: num_blocks must be >= 1, got {num_blocks}")
        self.channels, self.num_blocks = channels, num_blocks
        for i in range(num_blocks):
            self.add(f"block{i}", TemporalBlock(rng, channels, heads, ffn_mult, kernel, dtype))

    def blocks(self):
        return [getattr(self, f"block{i}") for i in range(self.num_blocks)]

    def forward(self, x):
        check_array("x", x, ("B", "T", "H", "W", self.channels))
        B, T, H, W, C = x.shape
        s = x.reshape(B, T, H * W, C)
        caches = []
        for blk in self.blocks():
            s, c = blk.forward(s)
            caches.append(c)
        return s.reshape(x.shape), SubWorldCache(tuple(caches), x.shape)

    def infer(self, x, past=None):
        """:meth:`forward` for the newest frames x (B, Tn, H, W, C) with one key/value
        cache per block (``past``: a list, or None at the first call). Returns
        (z (B, Tn, H, W, C), the updated list)."""
        check_array("x", x, ("B", "T", "H", "W", self.channels))
        B, T, H, W, C = x.shape
        s = to_sequences(x)
        past = [None] * self.num_blocks if past is None else past
        new = []
        for blk, p in zip(self.blocks(), past):
            s, p = blk.infer(s, p)
            new.append(p)
        return from_sequences(s, B, H, W), new

    def backward(self, dz, cache: SubWorldCache):
        B, T, H, W, C = cache.shape
        ds = dz.reshape(B, T, H * W, C)
        grads = {}
        for i in reversed(range(self.num_blocks)):
            d, g = getattr(self, f"block{i}").backward(ds, cache.blocks[i])
            ds = d["dx"]
            grads.update(prefix_grads(f"block{i}", g))
        return {"dx": ds.reshape(cache.shape)}, grads
