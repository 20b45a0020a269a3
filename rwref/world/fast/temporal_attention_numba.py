"""Masked (causal) temporal attention, Eq. 18, as Numba kernels: the fast twin of
``rwref.world.temporal_attention``.

The maths, the entry checks and :class:`TemporalAttentionCache` are the reference's
(``rwref/world/temporal_attention.py``, its backward in docs/derivations/attention.md);
``tests/world/fast/`` holds the parity tests that tie the two together.

Two layouts, one kernel:

* heads apart: q, k, v (B, Hd, T, d) with B = positions -> out (B, Hd, T, d)
  (``temporal_attention_forward/backward``, the layout of the NumPy reference);
* packed: the qkv linear's output as it comes, (B, T, P, 3 C) with C = Hd d and
  [q | k | v] along the last axis, P positions per sample -> out (B, T, P, C)
  (``packed_attention_forward/backward``). The world model uses this one: reading
  the heads and frames in place saves the split-heads and sequence-layout copies,
  which cost more than the attention itself.

The kernels take each array's layout as a ``RowLayout`` (offset and strides of the
row of frame a, head h, position p, sample b), so both layouts run the same code.
T is small (<= 16), so one (position, head) pair is a tiny dense problem, and the
kernel runs them in parallel with ``prange`` over B * Hd, without BLAS (not allowed
in prange).

What makes it fast (docs/performance.md has the measurements): rows of d = 16
features go through the explicit 16-lane dot and AXPY of ``rwref.nn.fast.simd_rows``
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

from ...nn.attention import AttentionGrads
from ...core.checks import check_array
from ...nn.fast.simd_rows import exp32_inplace, row_axpy, row_dot

from ..temporal_attention import TemporalAttentionCache, check_temporal_attention_inputs

__all__ = ["temporal_attention_forward", "temporal_attention_backward",
           "packed_attention_forward", "packed_attention_backward", "PackedAttentionCache"]


class PackedAttentionCache(NamedTuple):
    qkv: np.ndarray    # (B, T, P, 3 C)
    P: np.ndarray      # (B P, Hd, T, T) causal weights; pair (b P + p, h)
    scale: float
    heads: int


class RowLayout(NamedTuple):
    """Where row (sample b, position p, head h, frame a) of an array starts in its flat view:
    offset + b * batch + p * position + h * head + a * frame; the d features follow."""
    offset: int
    batch: int
    position: int
    head: int
    frame: int


class Dims(NamedTuple):
    batch: int         # B
    positions: int     # P (1 for the heads-apart layout)
    heads: int         # Hd
    frames: int        # T
    width: int         # d


def _heads_apart(B, Hd, T, d) -> RowLayout:
    """(B, Hd, T, d) contiguous."""
    return RowLayout(0, Hd * T * d, 0, T * d, d)


def _packed(B, T, P, channels, offset, d) -> RowLayout:
    """(B, T, P, channels) contiguous, head h's features at offset + h d."""
    return RowLayout(offset, T * P * channels, channels, d, P * channels)


@numba.njit(cache=True)
def _row(lay, b, p, h):
    return lay.offset + b * lay.batch + p * lay.position + h * lay.head


@numba.njit(cache=True)
def _count_finite_bits(bits, start, count, exponent):
    """How many of bits[start : start + count], float bit patterns, are finite: all
    exponent bits set means inf or NaN. Integer tests, so the caller's fast-math
    (which lets LLVM assume no NaN in float compares) cannot fold the check away."""
    row = bits[start:start + count]
    n = 0
    for i in range(count):
        n += (row[i] & exponent) != exponent
    return n


def _bits(flat):
    """The integer view of a flat float array and its exponent mask."""
    if flat.dtype == np.float32:
        return flat.view(np.int32), np.int32(0x7F800000)
    return flat.view(np.int64), np.int64(0x7FF0000000000000)


# Pairs of (position, head) per parallel task: each task allocates its own
# scratch once, and 256 tasks still balance two to a few dozen threads.
_TASKS = 256


@numba.njit(parallel=True, cache=True, fastmath=True)
def _forward_kernel(qf, kf, vf, lq, lk, lv, lo, dims, scale, zero, one, fast_exp, of, P, finite,
                    qb, kb, vb, exponent):
    # ``zero`` and ``one`` carry the input dtype, so float32 inputs accumulate in
    # float32 (vectorisable) and float64 inputs in float64.
    NB, NP, H, T, d = dims
    BH = NB * NP * H
    Pf = P.reshape(-1)
    lowest = zero - np.float32(87.0)         # exp of it is ~1e-38, reset to 0 below
    tasks = min(BH, _TASKS)
    for task in numba.prange(tasks):
        scratch = np.empty(T * T, dtype=np.int32)
        for bh in range(task * BH // tasks, (task + 1) * BH // tasks):
            h = bh % H
            p = (bh // H) % NP
            b = bh // (H * NP)
            # row a of this (position, head) starts at <x>0 + a <lx>.frame
            q0, k0, v0 = _row(lq, b, p, h), _row(lk, b, p, h), _row(lv, b, p, h)
            o0 = _row(lo, b, p, h)
            pbase = bh * T * T              # P[pair, a, c] is Pf[pbase + a T + c]
            # The entry check, fused: q, k and v are read here anyway, and a NumPy
            # np.isfinite pass over them cost as much as this whole kernel's softmax.
            # (qb, kb, vb are the arrays' integer views: see _count_finite_bits)
            n = 0
            for a in range(T):
                n += (_count_finite_bits(qb, q0 + a * lq.frame, d, exponent)
                      + _count_finite_bits(kb, k0 + a * lk.frame, d, exponent)
                      + _count_finite_bits(vb, v0 + a * lv.frame, d, exponent))
            finite[bh] = n
            # 1. scores S[a, c] = q_a . k_c / sqrt(d) minus each row's maximum, c <= a
            for a in range(T):
                row = pbase + a * T
                m = zero - np.finfo(qf.dtype).max
                for c in range(a + 1):
                    s = row_dot(qf, q0 + a * lq.frame, kf, k0 + c * lk.frame, d) * scale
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
            for a in range(T):
                out_row = of[o0 + a * lo.frame:o0 + a * lo.frame + d]
                for f in range(d):
                    out_row[f] = zero
            for c in range(T):
                for a in range(c, T):
                    row_axpy(Pf[pbase + a * T + c], vf, v0 + c * lv.frame, of, o0 + a * lo.frame, d)


@numba.njit(parallel=True, cache=True, fastmath=True)
def _backward_kernel(gf, qf, kf, vf, lg, lq, lk, lv, dims, P, scale, zero, dqf, dkf, dvf):
    # dq, dk, dv share the layouts of q, k, v (in the packed layout: one dqkv array).
    NB, NP, H, T, d = dims
    Pf = P.reshape(-1)
    for bh in numba.prange(NB * NP * H):
        h = bh % H
        p = (bh // H) % NP
        b = bh // (H * NP)
        q0, k0, v0 = _row(lq, b, p, h), _row(lk, b, p, h), _row(lv, b, p, h)
        g0 = _row(lg, b, p, h)
        pbase = bh * T * T
        # The gradients arrive uninitialised (np.empty): zeroing them here, one
        # (position, head) block per thread, is one pass less than np.zeros_like
        # and touches the fresh pages in parallel.
        for a in range(T):
            dq_row = dqf[q0 + a * lq.frame:q0 + a * lq.frame + d]   # slices: no negative-
            dk_row = dkf[k0 + a * lk.frame:k0 + a * lk.frame + d]   # index test, vectorises
            dv_row = dvf[v0 + a * lv.frame:v0 + a * lv.frame + d]
            for f in range(d):
                dq_row[f] = zero
                dk_row[f] = zero
                dv_row[f] = zero
        dP = np.empty(T, dtype=qf.dtype)
        for a in range(T):
            # dP[a, c] = dout_a . v_c and its P-weighted row sum
            rowsum = zero
            for c in range(a + 1):
                s = row_dot(gf, g0 + a * lg.frame, vf, v0 + c * lv.frame, d)
                dP[c] = s
                rowsum += Pf[pbase + a * T + c] * s
            for c in range(a + 1):
                pac = Pf[pbase + a * T + c]
                g = pac * (dP[c] - rowsum) * scale                                  # dS / sqrt(d)
                row_axpy(g, kf, k0 + c * lk.frame, dqf, q0 + a * lq.frame, d)     # dq_a += g k_c
                row_axpy(g, qf, q0 + a * lq.frame, dkf, k0 + c * lk.frame, d)     # dk_c += g q_a
                row_axpy(pac, gf, g0 + a * lg.frame, dvf, v0 + c * lv.frame, d)   # dv_c += P dout_a


def temporal_attention_forward(q, k, v):
    """Causal attention over T per (position, head); Numba. Returns (out, cache)."""
    check_temporal_attention_inputs(q, k, v, finite=False)   # finiteness: in the kernel
    q, k, v = (np.ascontiguousarray(a) for a in (q, k, v))
    B, H, T, d = q.shape
    out = np.empty_like(q)
    P = np.empty((B, H, T, T), dtype=q.dtype)
    finite = np.empty(B * H, dtype=np.int64)
    scale = 1.0 / math.sqrt(d)
    t = q.dtype.type
    lay = _heads_apart(B, H, T, d)
    (qb, exponent), (kb, _), (vb, _) = (_bits(a.reshape(-1)) for a in (q, k, v))
    _forward_kernel(q.reshape(-1), k.reshape(-1), v.reshape(-1), lay, lay, lay, lay,
                    Dims(B, 1, H, T, d), t(scale), t(0), t(1), q.dtype == np.float32,
                    out.reshape(-1), P, finite, qb, kb, vb, exponent)
    if not np.all(finite == 3 * T * d):  # some input was not finite
        check_temporal_attention_inputs(q, k, v, finite=True)   # raises, naming the entry
        raise ValueError("temporal attention: non-finite input")  # pragma: no cover
    return out, TemporalAttentionCache(q, k, v, P, scale)


def temporal_attention_backward(dout, cache: TemporalAttentionCache) -> AttentionGrads:
    """Gradients (dq, dk, dv) of the causal temporal attention; Numba."""
    q, k, v, P, scale = cache
    check_array("dout", dout, q.shape, finite=False)
    dout = np.ascontiguousarray(dout, dtype=q.dtype)
    B, H, T, d = q.shape
    dq, dk, dv = np.empty_like(q), np.empty_like(k), np.empty_like(v)   # zeroed in the kernel
    lay = _heads_apart(B, H, T, d)
    _backward_kernel(dout.reshape(-1), q.reshape(-1), k.reshape(-1), v.reshape(-1),
                     lay, lay, lay, lay, Dims(B, 1, H, T, d), P, q.dtype.type(scale),
                     q.dtype.type(0), dq.reshape(-1), dk.reshape(-1), dv.reshape(-1))
    return AttentionGrads(dq, dk, dv)


def packed_attention_forward(qkv, heads: int):
    """The same attention on the packed layout. qkv (B, T, P, 3 C) -> (out (B, T, P, C), cache).

    q, k, v of head h are qkv[..., h d:(h+1) d], [C + h d ...], [2 C + h d ...] with
    d = C / heads; frame a of position p of sample b attends to frames <= a of the
    same (b, p, h).
    """
    dims = check_array("qkv", qkv, ("B", "T", "P", None), finite=False)
    if qkv.dtype not in (np.float32, np.float64):
        raise TypeError(f"packed attention: qkv must be float32 or float64, got {qkv.dtype}")
    if heads < 1 or qkv.shape[-1] % (3 * heads):
        raise ValueError(f"packed attention: the last axis of qkv ({qkv.shape[-1]}) must be "
                         f"3 C with C a multiple of heads={heads}")
    qkv = np.ascontiguousarray(qkv)
    B, T, NP, C3 = qkv.shape
    C = C3 // 3
    d = C // heads
    out = np.empty((B, T, NP, C), qkv.dtype)
    P = np.empty((B * NP, heads, T, T), qkv.dtype)
    finite = np.empty(B * NP * heads, dtype=np.int64)
    scale = 1.0 / math.sqrt(d)
    t = qkv.dtype.type
    flat = qkv.reshape(-1)
    bits, exponent = _bits(flat)
    _forward_kernel(flat, flat, flat, _packed(B, T, NP, C3, 0, d), _packed(B, T, NP, C3, C, d),
                    _packed(B, T, NP, C3, 2 * C, d), _packed(B, T, NP, C, 0, d),
                    Dims(B, NP, heads, T, d), t(scale), t(0), t(1), qkv.dtype == np.float32,
                    out.reshape(-1), P, finite, bits, bits, bits, exponent)
    if not np.all(finite == 3 * T * d):
        check_array("qkv", qkv, (dims["B"], dims["T"], dims["P"], C3))   # names the bad entry
        raise ValueError("packed attention: non-finite input")  # pragma: no cover
    return out, PackedAttentionCache(qkv, P, scale, heads)


def packed_attention_backward(dout, cache: PackedAttentionCache):
    """dout (B, T, P, C) -> dqkv (B, T, P, 3 C), laid out as the forward's qkv."""
    qkv, P, scale, heads = cache
    B, T, NP, C3 = qkv.shape
    C = C3 // 3
    check_array("dout", dout, (B, T, NP, C), finite=False)
    dout = np.ascontiguousarray(dout, dtype=qkv.dtype)
    dqkv = np.empty_like(qkv)                     # every entry written by the kernel
    flat, dflat = qkv.reshape(-1), dqkv.reshape(-1)
    d = C // heads
    lq, lk, lv = (_packed(B, T, NP, C3, off, d) for off in (0, C, 2 * C))
    _backward_kernel(dout.reshape(-1), flat, flat, flat, _packed(B, T, NP, C, 0, d), lq, lk, lv,
                     Dims(B, NP, heads, T, d), P, qkv.dtype.type(scale),
                     qkv.dtype.type(0), dflat, dflat, dflat)
    return dqkv
