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


# Both kernels run the (position, head) pairs in chunks, one chunk per prange
# iteration, so the small scratch arrays are allocated once per chunk, not once
# per pair. Every inner loop runs over a contiguous axis of length d or T, which
# LLVM vectorises: the score row S[a, :] is built from a transposed copy of k
# (kt[f, c]), and out[a, :] = sum_c P[a, c] v[c, :] accumulates whole rows of v.
_PAIRS_PER_CHUNK = 64


@numba.njit(parallel=True, cache=True, fastmath=True)
def _forward_kernel(q, k, v, scale, zero, out, P):
    # ``zero`` carries the input dtype, so float32 inputs accumulate in float32
    # (vectorisable) and float64 inputs in float64.
    B, H, T, d = q.shape
    n_pairs = B * H
    n_chunks = (n_pairs + _PAIRS_PER_CHUNK - 1) // _PAIRS_PER_CHUNK
    for chunk in numba.prange(n_chunks):
        kt = np.empty((d, T), dtype=q.dtype)
        row = np.empty(T, dtype=q.dtype)
        for bh in range(chunk * _PAIRS_PER_CHUNK, min(n_pairs, (chunk + 1) * _PAIRS_PER_CHUNK)):
            b = bh // H
            h = bh % H
            for c in range(T):
                for f in range(d):
                    kt[f, c] = k[b, h, c, f]
            for a in range(T):
                n = a + 1                            # causal: keys 0..a
                for c in range(n):
                    row[c] = zero
                for f in range(d):
                    qf = q[b, h, a, f] * scale
                    for c in range(n):
                        row[c] += qf * kt[f, c]
                m = row[0]
                for c in range(1, n):
                    if row[c] > m:
                        m = row[c]
                total = zero
                for c in range(n):
                    e = np.exp(row[c] - m)
                    row[c] = e
                    total += e
                inv = 1 / total
                for f in range(d):
                    out[b, h, a, f] = zero
                for c in range(n):
                    p = row[c] * inv
                    P[b, h, a, c] = p
                    for f in range(d):
                        out[b, h, a, f] += p * v[b, h, c, f]
                for c in range(n, T):
                    P[b, h, a, c] = zero


@numba.njit(parallel=True, cache=True, fastmath=True)
def _backward_kernel(dout, q, k, v, P, scale, zero, dq, dk, dv):
    B, H, T, d = q.shape
    n_pairs = B * H
    n_chunks = (n_pairs + _PAIRS_PER_CHUNK - 1) // _PAIRS_PER_CHUNK
    for chunk in numba.prange(n_chunks):
        vt = np.empty((d, T), dtype=q.dtype)
        dS = np.empty(T, dtype=q.dtype)
        for bh in range(chunk * _PAIRS_PER_CHUNK, min(n_pairs, (chunk + 1) * _PAIRS_PER_CHUNK)):
            b = bh // H
            h = bh % H
            for c in range(T):
                for f in range(d):
                    vt[f, c] = v[b, h, c, f]
                    # the outputs are zeroed here, pair by pair in parallel and while the
                    # rows are in cache, instead of by np.zeros before the call
                    dq[b, h, c, f] = zero
                    dk[b, h, c, f] = zero
                    dv[b, h, c, f] = zero
            for a in range(T):
                n = a + 1
                # dP[a, c] = dout_a . v_c, built as a row like the forward's scores
                for c in range(n):
                    dS[c] = zero
                for f in range(d):
                    g = dout[b, h, a, f]
                    for c in range(n):
                        dS[c] += g * vt[f, c]
                rowsum = zero
                for c in range(n):
                    rowsum += P[b, h, a, c] * dS[c]
                for c in range(n):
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
