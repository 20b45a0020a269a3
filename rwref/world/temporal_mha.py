"""Multi-head causal temporal self-attention over sequences of frames (Eq. 18).

Every spatial position j of a scale i carries one token per frame,
z_{j,i}^0 .. z_{j,i}^{T-1}. Eq. 18 lets each position look back along time only:

    z^_{j,i}^{t} = TA(z_{j,i}^{t}, ..., z_{j,i}^{0})       (frame t sees frames <= t)

This module is the multi-head wrapper around the causal attention: the NumPy
reference ``rwref.world.temporal_attention`` or its Numba twin
``rwref.world.fast.temporal_attention_numba``. With S sequences (one per position and
batch element), C = Hd * d channels:

    [q | k | v] = x W_qkv^T + b_qkv                        (S, T, 3C), one GEMM
    q_h, k_h, v_h = split_heads(.)                          (S, Hd, T, d), c = h d + j
    o_h = softmax(q_h k_h^T / sqrt(d) + causal mask) v_h    the kernel, per (s, h)
    y   = merge_heads(o) W_o^T + b_o                        (S, T, C)

Backward, in reverse: the output linear, the kernel's (dq, dk, dv), the heads merged
back into one (S, T, 3C) cotangent, the qkv linear; x feeds q, k and v through the one
fused GEMM, so dx is a single ``dqkv W_qkv``.

Shapes: x (S, T, C) -> y (S, T, C), S sequences; or x (B, T, P, C) -> y (B, T, P, C),
P positions per sample with time on axis 1 (the world model's frames layout,
reshaped without a copy). No non-differentiable points (the mask is fixed).

The two kernels take different routes to the same numbers. "numpy" (the reference)
does what the equations say: sequences, split heads, attention, merge heads.
"numba" hands the qkv GEMM's output to ``packed_attention_forward``, which reads
each head and frame in place and writes the output where the out linear reads it:
no split, merge or layout copy in either direction.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..nn.attention import attention_forward, merge_heads, split_heads
from ..core.checks import check_array
from ..nn.linear import Linear, LinearCache
from ..nn.module import Module, prefix_grads

from .fast.temporal_attention_numba import (PackedAttentionCache, packed_attention_backward,
                                            packed_attention_forward, temporal_attention_backward,
                                            temporal_attention_forward)
from .temporal_attention import (TemporalAttentionCache, temporal_attention_backward_numpy,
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
    attn: TemporalAttentionCache | PackedAttentionCache   # .P (S, Hd, T, T): the weights
    out: LinearCache
    shape: tuple                     # x.shape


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
        """x (S, T, C) or (B, T, P, C) -> (y like x, cache)."""
        if x.ndim == 3:
            check_array("x", x, ("S", "T", self.channels))
        else:
            check_array("x", x, ("B", "T", "P", self.channels))
        qkv, qkv_cache = self.qkv.forward(x)                        # (..., 3C)
        if self.kernel == "numba":
            o, attn = packed_attention_forward(qkv if x.ndim == 4 else qkv[:, :, None],
                                               self.heads)          # (B, T, P, C)
            y, out_cache = self.out.forward(o.reshape(x.shape))
        else:
            y, attn, out_cache = self._forward_reference(qkv, x.shape)
        return y, TemporalSelfAttentionCache(qkv_cache, attn, out_cache, x.shape)

    def _forward_reference(self, qkv, shape):
        """Sequences, split heads, the causal attention, merge heads, the out linear."""
        fwd, _ = KERNELS[self.kernel]
        C, h = self.channels, self.heads
        seq = qkv if len(shape) == 3 else _to_sequences(qkv)        # (S, T, 3C)
        q, k, v = (split_heads(np.ascontiguousarray(seq[..., i * C:(i + 1) * C]), h)
                   for i in range(3))                               # (S, Hd, T, d)
        o, attn = fwd(q, k, v)
        o = merge_heads(o)
        o = o if len(shape) == 3 else _from_sequences(o, shape)
        y, out_cache = self.out.forward(o)
        return y, attn, out_cache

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
        shape = cache.shape
        dmerged, g_out = self.out.backward(dy, cache.out)
        if self.kernel == "numba":
            do = dmerged["dx"] if len(shape) == 4 else dmerged["dx"][:, :, None]
            dqkv = packed_attention_backward(do, cache.attn).reshape(shape[:-1] + (3 * self.channels,))
        else:
            _, bwd = KERNELS[self.kernel]
            do = dmerged["dx"] if len(shape) == 3 else _to_sequences(dmerged["dx"])
            ga = bwd(split_heads(do, self.heads), cache.attn)
            dqkv = np.concatenate([merge_heads(ga.dq), merge_heads(ga.dk), merge_heads(ga.dv)],
                                  axis=-1)                          # (S, T, 3C)
            dqkv = dqkv if len(shape) == 3 else _from_sequences(dqkv, shape)
        dx, g_qkv = self.qkv.backward(dqkv, cache.qkv)
        grads = {**prefix_grads("qkv", g_qkv), **prefix_grads("out", g_out)}
        return {"dx": dx["dx"]}, grads


def _to_sequences(a):
    """(B, T, P, F) -> (B P, T, F): one time series per position (row b P + p)."""
    B, T, P, F = a.shape
    return np.ascontiguousarray(a.transpose(0, 2, 1, 3)).reshape(B * P, T, F)


def _from_sequences(s, shape):
    """(B P, T, F) -> (B, T, P, F), the inverse of :func:`_to_sequences`."""
    B, T, P = shape[:3]
    return np.ascontiguousarray(s.reshape(B, P, T, -1).transpose(0, 2, 1, 3))
