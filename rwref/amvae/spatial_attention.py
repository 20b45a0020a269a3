"""Optional single-head spatial self-attention at latent resolution (OccWorld's mid block).

Off by default (``VAEModelConfig.attention = False``); OccWorld's VAE has one such block
in the middle of the encoder and of the decoder. Every latent cell attends to every
other cell of the same sample.

Forward, x (B, C, h, w), n = h w positions, t the (B, n, C) token view of GN(x):

    t = GN(x) reshaped to (B, n, C)             channel c of position (i, j) -> t[b, i w + j, c]
    a = MHA_1head(t)                            q, k, v, o projections (C x C) + softmax(q k^T / sqrt C) v
    y = x + a reshaped back to (B, C, h, w)     (residual)

Backward: dy flows to x twice (residual and through the attention); the attention's
own backward is ``rwref.nn.attention`` (derivation in docs/derivations/attention.md).
Smooth: no non-differentiable points.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..nn.attention import MultiHeadAttention
from ..nn.backend import resolve_ops
from ..core.checks import check_array
from ..nn.group_norm import GroupNorm
from ..nn.module import Module, prefix_grads

from .resblock import norm_groups_for

__all__ = ["SpatialAttention", "SpatialAttentionCache"]


class SpatialAttentionCache(NamedTuple):
    norm: tuple
    attn: tuple
    shape: tuple           # (B, C, h, w)


def _to_tokens(a: np.ndarray) -> np.ndarray:
    B, C, h, w = a.shape
    return np.ascontiguousarray(a.reshape(B, C, h * w).transpose(0, 2, 1))


def _from_tokens(t: np.ndarray, shape: tuple) -> np.ndarray:
    B, C, h, w = shape
    return np.ascontiguousarray(t.transpose(0, 2, 1).reshape(B, C, h, w))


class SpatialAttention(Module):
    """params: norm.{gamma, beta}, attn.{Wq, bq, Wk, bk, Wv, bv, Wo, bo}."""

    def __init__(self, rng: np.random.Generator, channels: int, max_groups: int = 8,
                 dtype=np.float32, kernel: str = "numba"):
        super().__init__()
        self.channels = channels
        self.add("norm", GroupNorm(norm_groups_for(channels, max_groups), channels, dtype=dtype,
                                         ops=resolve_ops(kernel)))
        self.add("attn", MultiHeadAttention(rng, channels, heads=1, dtype=dtype))

    def forward(self, x):
        """x (B, C, h, w) -> y (B, C, h, w)."""
        check_array("x", x, (None, self.channels, None, None))
        n, c_norm = self.norm.forward(x)
        a, c_attn = self.attn.forward(_to_tokens(n))
        return x + _from_tokens(a, x.shape), SpatialAttentionCache(c_norm, c_attn, x.shape)

    def backward(self, dy, cache: SpatialAttentionCache):
        grads = {}
        d, g = self.attn.backward(_to_tokens(dy), cache.attn)
        grads.update(prefix_grads("attn", g))
        d, g = self.norm.backward(_from_tokens(d["dx"], cache.shape), cache.norm)
        grads.update(prefix_grads("norm", g))
        return {"dx": dy + d["dx"]}, grads
