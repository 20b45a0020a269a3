"""The 2D ResNet encoder q_phi of the tokenizer (Eq. 8), OccWorld-style.

Input: the class embedding with height folded into channels (``class_embedding.py``),
x (B, Z E, X, Y). Output: the continuous latent s (B, C_lat, h, w) with
h = ceil(X / 2^n_down) (``resample.level_sizes``) and C_lat = (groups per pass) * D.

    h0 = conv_in(x)                                 3 x 3, Z E -> c_0
    for level l = 0 .. n_down - 1:
        h = ResBlock(c_{l-1} -> c_l)(h)              at level l's resolution
        h = Downsample(c_l)(h)                       stride-2 conv -> level l + 1
    h = ResBlock(c_{n_down - 1} -> c_mid)(h)         "mid" block at latent resolution
    h = SpatialAttention(c_mid)(h)                   optional (off by default)
    s = conv_out(swish(GN(h)))                       1 x 1, c_mid -> C_lat (the pre-quant conv)

c_l = channels[min(l, len(channels) - 1)] and c_mid = c_{n_down}: the preset's
``channels`` tuple gives the widths of the first levels and the last width repeats.
Backward: the blocks' backwards in reverse order (each module's docstring has its maths).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from ..nn.conv2d import Conv2d
from ..nn.module import Module, prefix_grads

from .resample import Downsample
from .resblock import NormSwish, ResBlock
from .spatial_attention import SpatialAttention

__all__ = ["Encoder2D", "EncoderCache", "level_channels"]


def level_channels(channels: tuple, level: int) -> int:
    """Width at resolution level ``level``: channels[level], the last entry repeating."""
    if not channels:
        raise ValueError("channels: need at least one encoder width")
    return int(channels[min(level, len(channels) - 1)])


class EncoderCache(NamedTuple):
    conv_in: tuple
    levels: list           # [(res cache, down cache)] per level
    mid: tuple
    attn: tuple | None
    pre_out: tuple
    conv_out: tuple


class Encoder2D(Module):
    """params: conv_in.*, res{l}.*, down{l}.*, mid.*, [attn.*], pre_out.*, conv_out.*."""

    def __init__(self, rng: np.random.Generator, in_channels: int, channels: tuple, n_down: int,
                 latent_channels: int, attention: bool = False, max_groups: int = 8,
                 dtype=np.float32, kernel: str = "numba"):
        super().__init__()
        if n_down < 0:
            raise ValueError(f"Encoder2D: n_down must be >= 0, got {n_down}")
        self.in_channels, self.n_down, self.attention = in_channels, n_down, attention
        self.latent_channels = latent_channels
        c_prev = level_channels(channels, 0)
        self.add("conv_in", Conv2d(rng, in_channels, c_prev, 3, padding=1, dtype=dtype))
        for lev in range(n_down):
            c = level_channels(channels, lev)
            self.add(f"res{lev}", ResBlock(rng, c_prev, c, max_groups, dtype, kernel))
            self.add(f"down{lev}", Downsample(rng, c, dtype))
            c_prev = c
        c_mid = level_channels(channels, n_down)
        self.add("mid", ResBlock(rng, c_prev, c_mid, max_groups, dtype, kernel))
        if attention:
            self.add("attn", SpatialAttention(rng, c_mid, max_groups, dtype, kernel))
        self.add("pre_out", NormSwish(c_mid, max_groups, dtype, kernel))
        self.add("conv_out", Conv2d(rng, c_mid, latent_channels, 1, dtype=dtype))

    def forward(self, x):
        """x (B, Z E, X, Y) -> s (B, C_lat, h, w)."""
        check_array("x", x, (None, self.in_channels, None, None))
        h, c_in = self.conv_in.forward(x)
        levels = []
        for lev in range(self.n_down):
            h, c_res = getattr(self, f"res{lev}").forward(h)
            h, c_down = getattr(self, f"down{lev}").forward(h)
            levels.append((c_res, c_down))
        h, c_mid = self.mid.forward(h)
        c_attn = None
        if self.attention:
            h, c_attn = self.attn.forward(h)
        a, c_pre = self.pre_out.forward(h)
        s, c_out = self.conv_out.forward(a)
        return s, EncoderCache(c_in, levels, c_mid, c_attn, c_pre, c_out)

    def backward(self, ds, cache: EncoderCache):
        grads = {}

        def back(name, d, c):
            dd, g = getattr(self, name).backward(d, c)
            grads.update(prefix_grads(name, g))
            return dd["dx"]

        d = back("conv_out", ds, cache.conv_out)
        d = back("pre_out", d, cache.pre_out)
        if self.attention:
            d = back("attn", d, cache.attn)
        d = back("mid", d, cache.mid)
        for lev in reversed(range(self.n_down)):
            c_res, c_down = cache.levels[lev]
            d = back(f"down{lev}", d, c_down)
            d = back(f"res{lev}", d, c_res)
        d = back("conv_in", d, cache.conv_in)
        return {"dx": d}, grads
