"""The 2D ResNet decoder p_theta of the tokenizer (Eq. 10), mirroring ``encoder.py``.

Input: quantised latents s' (B, C_lat, h, w). Output: decoded features
f (B, Z E, X, Y), one E-vector per voxel column height z (channel z E + e); the tied
head (``class_embedding.tied_logits_forward``) turns them into class logits.

    h = conv_in(s')                                  3 x 3, C_lat -> c_mid (the post-quant conv)
    h = ResBlock(c_mid -> c_mid)(h)                  "mid" block
    h = SpatialAttention(c_mid)(h)                   optional (off by default)
    for level l = n_down - 1 .. 0:
        h = Upsample(c_{l+1})(h, size of level l)    nearest x2, crop, 3 x 3 conv
        h = ResBlock(c_{l+1} -> c_l)(h)
    f = conv_out(swish(GN(h)))                       3 x 3, c_0 -> Z E

c_l as in the encoder (``encoder.level_channels``), c_{n_down} = c_mid. The output
size (X, Y) is passed in, so odd latent sizes (ceil division on the way down) come
back exactly. Backward: the blocks' backwards in reverse order.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from ..nn.conv2d import Conv2d
from ..nn.module import Module, prefix_grads

from .encoder import level_channels
from .resample import Upsample, level_sizes
from .resblock import NormSwish, ResBlock
from .spatial_attention import SpatialAttention

__all__ = ["Decoder2D", "DecoderCache"]


class DecoderCache(NamedTuple):
    conv_in: tuple
    mid: tuple
    attn: tuple | None
    levels: list            # [(up cache, res cache)] from level n_down - 1 down to 0
    pre_out: tuple
    conv_out: tuple


class Decoder2D(Module):
    """params: conv_in.*, mid.*, [attn.*], up{l}.*, res{l}.*, pre_out.*, conv_out.*."""

    def __init__(self, rng: np.random.Generator, latent_channels: int, channels: tuple,
                 n_down: int, out_channels: int, attention: bool = False, max_groups: int = 8,
                 dtype=np.float32, kernel: str = "numba"):
        super().__init__()
        self.latent_channels, self.n_down, self.attention = latent_channels, n_down, attention
        c_mid = level_channels(channels, n_down)
        self.add("conv_in", Conv2d(rng, latent_channels, c_mid, 3, padding=1, dtype=dtype))
        self.add("mid", ResBlock(rng, c_mid, c_mid, max_groups, dtype, kernel))
        if attention:
            self.add("attn", SpatialAttention(rng, c_mid, max_groups, dtype, kernel))
        for lev in reversed(range(n_down)):
            c_above, c = level_channels(channels, lev + 1), level_channels(channels, lev)
            self.add(f"up{lev}", Upsample(rng, c_above, dtype))
            self.add(f"res{lev}", ResBlock(rng, c_above, c, max_groups, dtype, kernel))
        c0 = level_channels(channels, 0)
        self.add("pre_out", NormSwish(c0, max_groups, dtype, kernel))
        self.add("conv_out", Conv2d(rng, c0, out_channels, 3, padding=1, dtype=dtype))

    def forward(self, s, out_hw: tuple):
        """s (B, C_lat, h, w) -> f (B, Z E, *out_hw); h must equal ceil(X / 2^n_down)."""
        check_array("s", s, (None, self.latent_channels, None, None))
        sizes = level_sizes(out_hw, self.n_down)
        if tuple(s.shape[2:]) != sizes[-1]:
            raise ValueError(f"s: latent grid {s.shape[2:]} does not match the output size "
                             f"{tuple(out_hw)} (expected {sizes[-1]} after {self.n_down} "
                             "stride-2 levels)")
        h, c_in = self.conv_in.forward(s)
        h, c_mid = self.mid.forward(h)
        c_attn = None
        if self.attention:
            h, c_attn = self.attn.forward(h)
        levels = []
        for lev in reversed(range(self.n_down)):
            h, c_up = getattr(self, f"up{lev}").forward(h, sizes[lev])
            h, c_res = getattr(self, f"res{lev}").forward(h)
            levels.append((c_up, c_res))
        a, c_pre = self.pre_out.forward(h)
        f, c_out = self.conv_out.forward(a)
        return f, DecoderCache(c_in, c_mid, c_attn, levels, c_pre, c_out)

    def backward(self, df, cache: DecoderCache):
        grads = {}

        def back(name, d, c):
            dd, g = getattr(self, name).backward(d, c)
            grads.update(prefix_grads(name, g))
            return dd["dx"]

        d = back("conv_out", df, cache.conv_out)
        d = back("pre_out", d, cache.pre_out)
        # cache.levels runs n_down - 1 .. 0, so walk it backwards: level 0 first.
        for lev, (c_up, c_res) in zip(range(self.n_down), reversed(cache.levels)):
            d = back(f"res{lev}", d, c_res)
            d = back(f"up{lev}", d, c_up)
        if self.attention:
            d = back("attn", d, cache.attn)
        d = back("mid", d, cache.mid)
        d = back("conv_in", d, cache.conv_in)
        return {"ds": d}, grads
