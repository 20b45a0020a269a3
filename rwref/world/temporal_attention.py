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

What makes it fast (docs/performance.md has the measurements): rows of d = 16
features go through the explicit 16-lane dot and AXPY of ``rwref.nn.simd_rows``
(LLVM leaves a 16-element loop scalar); the softmax's exp runs over a whole
T x T block with the vectorisable float32 polynomial ``exp32_inplace`` (float64
keeps ``np.exp``); P v is accumulated with the value row outermost, so that
consecutive AXPYs write different output rows; and the entry check for NaN and
inf is counted in the kernel (``count_finite``) on values it reads anyway.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from rwref.nn.attention import AttentionCache, AttentionGrads, attention_backward, attention_forward
from rwref.nn.checks import check_array
from rwref.nn.simd_rows import count_finite, exp32_inplace, row_axpy, row_dot

__all__ = ["temporal_attention_forward", "temporal_attention_backward",
           "temporal_attention_forward_numpy", "temporal_attention_backward_numpy",
           "TemporalAttentionCache"]


class TemporalAttentionCache(NamedTuple):
    q: np.ndarray
    k: np.ndarray
    v: np.ndarray
    P: np.ndarray      # (B, Hd, T, T) causal weights, 0 above the diagonal
    scale: float


# Pairs of (position, head) per parallel task: each task allocates its own
# scratch once, and 256 tasks still balance two to a few dozen threads.
_TASKS = 256


@numba.njit(parallel=True, cache=True, fastmath=True)
def _forward_kernel(q, k, v, scale, zero, one, fast_exp, out, P, finite):
    # ``zero`` and ``one`` carry the input dtype, so float32 inputs accumulate in
    # float32 (vectorisable) and float64 inputs in float64.
    B, H, T, d = q.shape
    BH = B * H
    qf, kf, vf, of, Pf = q.reshape(-1), k.reshape(-1), v.reshape(-1), out.reshape(-1), P.reshape(-1)
    lowest = zero - np.float32(87.0)         # exp of it is ~1e-38, reset to 0 below
    tasks = min(BH, _TASKS)
    for task in numba.prange(tasks):
        scratch = np.empty(T * T, dtype=np.int32)
        for bh in range(task * BH // tasks, (task + 1) * BH // tasks):
            base = bh * T * d               # row a of this (position, head) is base + a d
            pbase = bh * T * T              # P[b, h, a, c] is Pf[pbase + a T + c]
            # The entry check, fused: q, k and v are read here anyway, and a NumPy
            # np.isfinite pass over them cost as much as this whole kernel's softmax.
            finite[bh] = (count_finite(qf, base, T * d) + count_finite(kf, base, T * d)
                          + count_finite(vf, base, T * d))
            # 1. scores S[a, c] = q_a . k_c / sqrt(d) minus each row's maximum, c <= a
            for a in range(T):
                row = pbase + a * T
                m = zero - np.finfo(q.dtype).max
                for c in range(a + 1):
                    s = row_dot(qf, base + a * d, kf, base + c * d, d) * scale
                    Pf[row + c] = s
                    if s > m:
                        m = s
                for c in range(a + 1):
                    Pf[row + c] -= m
                for c in range(a + 1, T):
                    Pf[row + c] = lowest
            # 2. exp of the whole T x T block in one loop: the polynomial exp
            #    vectorises over 225 values, where a libm call per value cannot.
            if fast_exp:
                exp32_inplace(Pf, pbase, T * T, scratch)
            else:
                for i in range(pbase, pbase + T * T):
                    Pf[i] = np.exp(Pf[i])
            # 3. normalise each row; P is exactly 0 above the diagonal
            for a in range(T):
                row = pbase + a * T
                total = zero
                for c in range(a + 1):
                    total += Pf[row + c]
                inv = one / total
                for c in range(a + 1):
                    Pf[row + c] *= inv
                for c in range(a + 1, T):
                    Pf[row + c] = zero
            # 4. out_a = sum_{c <= a} P[a, c] v_c as AXPYs along the features,
            #    value row c outermost: consecutive AXPYs then write different
            #    output rows, instead of waiting on one row's previous update.
            out_block = of[base:base + T * d]
            for i in range(T * d):
                out_block[i] = zero
            for c in range(T):
                for a in range(c, T):
                    row_axpy(Pf[pbase + a * T + c], vf, base + c * d, of, base + a * d, d)


@numba.njit(parallel=True, cache=True, fastmath=True)
def _backward_kernel(dout, q, k, v, P, scale, zero, dq, dk, dv):
    B, H, T, d = q.shape
    gf, qf, kf, vf = dout.reshape(-1), q.reshape(-1), k.reshape(-1), v.reshape(-1)
    dqf, dkf, dvf = dq.reshape(-1), dk.reshape(-1), dv.reshape(-1)
    for bh in numba.prange(B * H):
        b = bh // H
        h = bh % H
        base = bh * T * d
        # The gradients arrive uninitialised (np.empty): zeroing them here, one
        # (position, head) block per thread, is one pass less than np.zeros_like
        # and touches the fresh pages in parallel.
        dq_block, dk_block, dv_block = (dqf[base:base + T * d], dkf[base:base + T * d],
                                        dvf[base:base + T * d])
        for i in range(T * d):               # slices: no negative-index test, vectorises
            dq_block[i] = zero
            dk_block[i] = zero
            dv_block[i] = zero
        dP = np.empty(T, dtype=q.dtype)
        for a in range(T):
            # dP[a, c] = dout_a . v_c and its P-weighted row sum
            rowsum = zero
            for c in range(a + 1):
                s = row_dot(gf, base + a * d, vf, base + c * d, d)
                dP[c] = s
                rowsum += P[b, h, a, c] * s
            for c in range(a + 1):
                pac = P[b, h, a, c]
                g = pac * (dP[c] - rowsum) * scale          # dS[a, c] / sqrt(d)
                row_axpy(g, kf, base + c * d, dqf, base + a * d, d)     # dq_a += g k_c
                row_axpy(g, qf, base + a * d, dkf, base + c * d, d)     # dk_c += g q_a
                row_axpy(pac, gf, base + a * d, dvf, base + c * d, d)   # dv_c += P dout_a


def _check(q, k, v, finite):
    dims = check_array("q", q, ("B", "Hd", "T", "d"), finite=finite)
    check_array("k", k, ("B", "Hd", "T", "d"), dims, finite=finite)
    check_array("v", v, ("B", "Hd", "T", "d"), dims, finite=finite)
    if q.dtype != k.dtype or q.dtype != v.dtype:
        raise TypeError(f"q, k, v must share a dtype, got {q.dtype}, {k.dtype}, {v.dtype}")


def temporal_attention_forward(q, k, v):
    """Causal attention over T per (position, head); Numba. Returns (out, cache)."""
    _check(q, k, v, finite=False)        # shapes here; finiteness inside the kernel
    q, k, v = (np.ascontiguousarray(a) for a in (q, k, v))
    B, H, T, d = q.shape
    out = np.empty_like(q)
    P = np.empty((B, H, T, T), dtype=q.dtype)
    finite = np.empty(B * H, dtype=np.int64)
    scale = 1.0 / math.sqrt(d)
    t = q.dtype.type
    _forward_kernel(q, k, v, t(scale), t(0), t(1), q.dtype == np.float32, out, P, finite)
    if not np.all(finite == 3 * T * d):  # some input was not finite
        _check(q, k, v, finite=True)     # raises, naming the array and the first bad index
        raise ValueError("temporal attention: non-finite input")  # pragma: no cover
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
    _check(q, k, v, finite=True)
    out, c = attention_forward(q, k, v, causal=True)
    return out, TemporalAttentionCache(c.q, c.k, c.v, c.P, c.scale)


def temporal_attention_backward_numpy(dout, cache: TemporalAttentionCache) -> AttentionGrads:
    return attention_backward(dout, AttentionCache(cache.q, cache.k, cache.v, cache.P, cache.scale))
