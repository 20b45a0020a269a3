"""Multi-head causal temporal self-attention over sequences of frames (Eq. 18).

Every spatial position j of a scale i carries one token per frame,
z_{j,i}^0 .. z_{j,i}^{T-1}. Eq. 18 lets each position look back along time only:

    z^_{j,i}^{t} = TA(z_{j,i}^{t}, ..., z_{j,i}^{0})       (frame t sees frames <= t)

This module is the multi-head wrapper around the causal kernel
``rwref.world.temporal_attention`` (Numba; its NumPy twin is
``rwref.nn.attention.attention_forward(causal=True)``). With S sequences (one per
position and batch element), C = Hd * d channels:

    [q | k | v] = x W_qkv^T + b_qkv                        (S, T, 3C), one GEMM
    q_h, k_h, v_h = split_heads(.)                          (S, Hd, T, d), c = h d + j
    o_h = softmax(q_h k_h^T / sqrt(d) + causal mask) v_h    the kernel, per (s, h)
    y   = merge_heads(o) W_o^T + b_o                        (S, T, C)

Backward, in reverse: the output linear, the kernel's (dq, dk, dv), the heads merged
back into one (S, T, 3C) cotangent, the qkv linear; x feeds q, k and v through the one
fused GEMM, so dx is a single ``dqkv W_qkv``.

Shapes: x (S, T, C) -> y (S, T, C). No non-differentiable points (the mask is fixed).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from rwref.nn.attention import attention_forward, merge_heads, split_heads
from rwref.nn.checks import check_array
from rwref.nn.linear import Linear, LinearCache
from rwref.nn.module import Module, prefix_grads

from .temporal_attention import (TemporalAttentionCache, temporal_attention_backward,
                                 temporal_attention_backward_numpy, temporal_attention_forward,
                                 temporal_attention_forward_numpy)

__all__ = ["TemporalSelfAttention", "TemporalSelfAttentionCache", "KERNELS"]

# "numba" is the fast kernel; "numpy" its reference twin (same maths, for parity tests
# and for the benchmark's baseline).
KERNELS = {
    "numba": (temporal_attention_forward, temporal_attention_backward),
    "numpy": (temporal_attention_forward_numpy, temporal_attention_backward_numpy),
}


class TemporalSelfAttentionCache(NamedTuple):
    qkv: LinearCache
    attn: TemporalAttentionCache     # attn.P (S, Hd, T, T) are the attention weights
    out: LinearCache


class TemporalSelfAttention(Module):
    """params: qkv.W (3C, C), qkv.b (3C,), out.W (C, C), out.b (C,)."""

    def __init__(self, rng: np.random.Generator, channels: int, heads: int,
                 kernel: str = "numba", dtype=np.float32):
        super().__init__()
        if heads < 1 or channels % heads != 0:
            raise ValueError(f"TemporalSelfAttention: channels C={channels} must be a positive "
                             f"multiple of heads={heads} (C = heads * d)")
        if kernel not in KERNELS:
            raise ValueError(f"TemporalSelfAttention: kernel must be one of {sorted(KERNELS)}, "
                             f"got {kernel!r}")
        self.channels, self.heads, self.kernel = channels, heads, kernel
        self.add("qkv", Linear(rng, channels, 3 * channels, dtype=dtype))
        self.add("out", Linear(rng, channels, channels, dtype=dtype))

    def forward(self, x):
        """x (S, T, C) -> (y (S, T, C), cache)."""
        check_array("x", x, ("S", "T", self.channels))
        fwd, _ = KERNELS[self.kernel]
        C, h = self.channels, self.heads
        qkv, qkv_cache = self.qkv.forward(x)                        # (S, T, 3C)
        q, k, v = (split_heads(np.ascontiguousarray(qkv[..., i * C:(i + 1) * C]), h)
                   for i in range(3))                               # (S, Hd, T, d)
        o, attn = fwd(q, k, v)
        y, out_cache = self.out.forward(merge_heads(o))
        return y, TemporalSelfAttentionCache(qkv_cache, attn, out_cache)

    def infer(self, x, past=None):
        """Inference with a key/value cache (rollouts; no backward).

        x (S, Tn, C) are the Tn newest frames; ``past`` = (k, v), each (S, Hd, T0, d),
        holds the keys and values of the T0 frames before them (None: T0 = 0). New
        frame T0 + i attends to frames 0 .. T0 + i, so the outputs equal those of
        :meth:`forward` on all T0 + Tn frames. Returns (y (S, Tn, C), (k, v) of all
        T0 + Tn frames).
        """
        check_array("x", x, ("S", "T", self.channels))
        C, h = self.channels, self.heads
        qkv, _ = self.qkv.forward(x)
        q, k, v = (split_heads(np.ascontiguousarray(qkv[..., i * C:(i + 1) * C]), h)
                   for i in range(3))                               # (S, Hd, Tn, d)
        if past is not None:
            k = np.concatenate([past[0], k], axis=2)
            v = np.concatenate([past[1], v], axis=2)
        Tn, Tk = q.shape[2], k.shape[2]
        allowed = np.arange(Tk)[None, :] <= (Tk - Tn) + np.arange(Tn)[:, None]   # (Tn, Tk)
        o, _ = attention_forward(q, k, v, mask=allowed)
        y, _ = self.out.forward(merge_heads(o))
        return y, (k, v)

    def backward(self, dy, cache: TemporalSelfAttentionCache):
        _, bwd = KERNELS[self.kernel]
        dmerged, g_out = self.out.backward(dy, cache.out)
        ga = bwd(split_heads(dmerged["dx"], self.heads), cache.attn)
        dqkv = np.concatenate([merge_heads(ga.dq), merge_heads(ga.dk), merge_heads(ga.dv)],
                              axis=-1)                              # (S, T, 3C)
        dx, g_qkv = self.qkv.backward(dqkv, cache.qkv)
        grads = {**prefix_grads("qkv", g_qkv), **prefix_grads("out", g_out)}
        return {"dx": dx["dx"]}, grads
