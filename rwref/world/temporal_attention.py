"""Masked (causal) temporal attention, Eq. 18, as a Numba kernel.

At every spatial position j of scale i the world model attends along time only:

    z^_{j,i}^{T+1} = TA(z_{j,i}^T, ..., z_{j,i}^{T-t})

which is scaled dot-product attention with a causal mask over the T frames of
one position, for every (position, head) pair independently:

    S[a, b] = q_a . k_b / sqrt(d)   for b <= a   (frame a sees frames 0..a)
    P[a, :] = softmax(S[a, :]),     out[a] = sum_b P[a, b] v_b

Backward (docs/derivations/attention.md):

    dv_b = sum_a P[a, b] dout_a,  dP[a, b] = dout_a . v_b
    dS[a, b] = P[a, b] (dP[a, b] - sum_c P[a, c] dP[a, c])
    dq_a = sum_b dS[a, b] k_b / sqrt(d),  dk_b = sum_a dS[a, b] q_a / sqrt(d)

Shapes: q, k, v (B, Hd, T, d) with B = positions -> out (B, Hd, T, d). The
NumPy twin is ``rwref.nn.attention.attention_forward(q, k, v, causal=True)``
(the one a reader studies); this file only makes it fast: T is small (<= 16),
so one (position, head) pair is a tiny dense problem, and the kernel runs them
in parallel with ``prange`` over B * Hd, without BLAS (not allowed in prange).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from rwref.nn.attention import AttentionCache, AttentionGrads, attention_backward, attention_forward
from rwref.nn.checks import check_array

__all__ = ["temporal_attention_forward", "temporal_attention_backward",
           "temporal_attention_forward_numpy", "temporal_attention_backward_numpy",
           "TemporalAttentionCache"]


class TemporalAttentionCache(NamedTuple):
    q: np.ndarray
    k: np.ndarray
    v: np.ndarray
    P: np.ndarray      # (B, Hd, T, T) causal weights, 0 above the diagonal
    scale: float


@numba.njit(parallel=True, cache=True, fastmath=True)
def _forward_kernel(q, k, v, scale, zero, out, P):
    # ``zero`` carries the input dtype, so float32 inputs accumulate in float32
    # (vectorisable) and float64 inputs in float64.
    B, H, T, d = q.shape
    for bh in numba.prange(B * H):
        b = bh // H
        h = bh % H
        for a in range(T):
            # The running maximum in the input dtype: a float64 -inf here would make
            # every exp below a float64 exp (measured 20 % slower in float32).
            m = zero - np.finfo(q.dtype).max
            for c in range(a + 1):          # causal: keys 0..a
                s = zero
                for f in range(d):
                    s += q[b, h, a, f] * k[b, h, c, f]
                s *= scale
                P[b, h, a, c] = s
                if s > m:
                    m = s
            total = zero
            for c in range(a + 1):
                e = np.exp(P[b, h, a, c] - m)
                P[b, h, a, c] = e
                total += e
            inv = 1 / total
            # out_a = sum_c P[a, c] v_c as AXPYs over the feature axis: each
            # inner loop runs along contiguous memory and has no reduction, so
            # it vectorises (a dot over c would stride through v).
            for f in range(d):
                out[b, h, a, f] = zero
            for c in range(a + 1):
                p = P[b, h, a, c] * inv
                P[b, h, a, c] = p
                for f in range(d):
                    out[b, h, a, f] += p * v[b, h, c, f]
            for c in range(a + 1, T):
                P[b, h, a, c] = zero


@numba.njit(parallel=True, cache=True, fastmath=True)
def _backward_kernel(dout, q, k, v, P, scale, zero, dq, dk, dv):
    B, H, T, d = q.shape
    for bh in numba.prange(B * H):
        b = bh // H
        h = bh % H
        # The gradients arrive uninitialised (np.empty): zeroing them here, one
        # (position, head) block per thread, is one pass less than np.zeros_like
        # and touches the fresh pages in parallel.
        for a in range(T):
            for f in range(d):
                dq[b, h, a, f] = zero
                dk[b, h, a, f] = zero
                dv[b, h, a, f] = zero
        dS = np.zeros(T, dtype=q.dtype)
        for a in range(T):
            # dP[a, c] = dout_a . v_c and its P-weighted row sum
            rowsum = zero
            for c in range(a + 1):
                s = zero
                for f in range(d):
                    s += dout[b, h, a, f] * v[b, h, c, f]
                dS[c] = s
                rowsum += P[b, h, a, c] * s
            for c in range(a + 1):
                pac = P[b, h, a, c]
                g = pac * (dS[c] - rowsum) * scale
                for f in range(d):
                    dq[b, h, a, f] += g * k[b, h, c, f]
                    dk[b, h, c, f] += g * q[b, h, a, f]
                    dv[b, h, c, f] += pac * dout[b, h, a, f]


def _check(q, k, v):
    dims = check_array("q", q, ("B", "Hd", "T", "d"))
    check_array("k", k, ("B", "Hd", "T", "d"), dims)
    check_array("v", v, ("B", "Hd", "T", "d"), dims)
    if q.dtype != k.dtype or q.dtype != v.dtype:
        raise TypeError(f"q, k, v must share a dtype, got {q.dtype}, {k.dtype}, {v.dtype}")


def temporal_attention_forward(q, k, v):
    """Causal attention over T per (position, head); Numba. Returns (out, cache)."""
    _check(q, k, v)
    q, k, v = (np.ascontiguousarray(a) for a in (q, k, v))
    B, H, T, d = q.shape
    out = np.empty_like(q)
    P = np.empty((B, H, T, T), dtype=q.dtype)
    scale = 1.0 / math.sqrt(d)
    _forward_kernel(q, k, v, q.dtype.type(scale), q.dtype.type(0), out, P)
    return out, TemporalAttentionCache(q, k, v, P, scale)


def temporal_attention_backward(dout, cache: TemporalAttentionCache) -> AttentionGrads:
    """Gradients (dq, dk, dv) of the causal temporal attention; Numba."""
    q, k, v, P, scale = cache
    check_array("dout", dout, q.shape, finite=False)
    dout = np.ascontiguousarray(dout, dtype=q.dtype)
    dq, dk, dv = np.empty_like(q), np.empty_like(k), np.empty_like(v)   # zeroed in the kernel
    _backward_kernel(dout, q, k, v, P, q.dtype.type(scale), q.dtype.type(0), dq, dk, dv)
    return AttentionGrads(dq, dk, dv)


# The NumPy twins: the library's reference attention with the causal mask.
def temporal_attention_forward_numpy(q, k, v):
    _check(q, k, v)
    out, c = attention_forward(q, k, v, causal=True)
    return out, TemporalAttentionCache(c.q, c.k, c.v, c.P, c.scale)


def temporal_attention_backward_numpy(dout, cache: TemporalAttentionCache) -> AttentionGrads:
    return attention_backward(dout, AttentionCache(cache.q, cache.k, cache.v, cache.P, cache.scale))
