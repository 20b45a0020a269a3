"""Numba twin of the softmax cross-entropy (``rwref.nn.cross_entropy``).

Same signature, maths and cache (p, targets, w_norm) as the reference; per row n of
the logits z (N, C), one pass computes everything the loss and its backward need:

    m = max_c z[n, c],   e[c] = exp(z[n, c] - m),   s = sum_c e[c]
    p[n, :] = e / s,     nll[n] = log s - (z[n, t_n] - m)

and the backward is one pass too: dlogits[n, :] = dloss w_norm[n] (p[n, :] - onehot(t_n)).
The reference spends ~8 NumPy passes (max, subtract, exp, sum, log, subtract, exp,
gather) on the same numbers. The weights, the ignored entries and the final weighted
sum stay NumPy (O(N), as in the reference). float32 takes exp from
``simd_rows.exp32_inplace``; float64 calls libm. Agreement with the reference is to
rounding (``tests/nn/fast/test_cross_entropy.py``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ...core.checks import check_array
from ..cross_entropy import (CrossEntropyCache, CrossEntropyGrads, check_labels,
                             check_scalar_cotangent)
from .simd_rows import exp32_inplace

__all__ = ["cross_entropy_forward", "cross_entropy_backward"]

_ROWS = 256            # rows per parallel chunk


@numba.njit(parallel=True, cache=True, fastmath=True)
def _forward_kernel(z, targets, fast_exp, p, nll):
    N, C = z.shape
    pf = p.reshape(-1)
    for chunk in numba.prange((N + _ROWS - 1) // _ROWS):
        scratch = np.empty(C, np.int32)
        for n in range(chunk * _ROWS, min(N, (chunk + 1) * _ROWS)):
            zn, pn = z[n], p[n]
            m = zn[0]
            for c in range(1, C):
                m = max(m, zn[c])
            for c in range(C):
                pn[c] = zn[c] - m
            if fast_exp:
                exp32_inplace(pf, n * C, C, scratch)
            else:
                for c in range(C):
                    pn[c] = math.exp(pn[c])
            s = pn[0] - pn[0]
            for c in range(C):
                s += pn[c]
            inv = 1.0 / s
            for c in range(C):
                pn[c] *= inv
            nll[n] = math.log(s) - (zn[targets[n]] - m)


@numba.njit(parallel=True, cache=True, fastmath=True)
def _backward_kernel(g, p, targets, w_norm, dlogits):
    N, C = p.shape
    for n in numba.prange(N):
        scale = g * w_norm[n]
        pn, dn = p[n], dlogits[n]
        for c in range(C):
            dn[c] = scale * pn[c]
        dn[targets[n]] -= scale


def cross_entropy_forward(logits: np.ndarray, targets: np.ndarray, ignore_index: int | None = None,
                          class_weights: np.ndarray | None = None):
    """Mean (or class-weighted mean) softmax cross-entropy; see the reference's docstring.

    logits (N, C) float32/float64, targets (N,) int, class_weights (C,) >= 0 or None.
    Returns ``(loss, CrossEntropyCache)``.
    """
    dims = check_array("logits", logits, ("N", "C"))
    check_labels("targets", targets, dims["C"], ignore_index, dims["N"])
    if logits.dtype not in (np.float32, np.float64):
        raise TypeError(f"cross_entropy (numba): logits must be float32 or float64, got {logits.dtype}")
    if class_weights is not None:
        check_array("class_weights", class_weights, ("C",), dims)
        if (class_weights < 0).any():
            raise ValueError("class_weights: weights must be >= 0, got "
                             f"{class_weights[np.argmax(class_weights < 0)]}")
    kept = np.ones(targets.shape, bool) if ignore_index is None else targets != ignore_index
    safe_t = np.where(kept, targets, 0)            # any valid index: the entry gets weight 0
    w = np.where(kept, 1.0 if class_weights is None else class_weights[safe_t], 0.0)
    total = w.sum()
    w_norm = w / total if total > 0 else np.zeros_like(w)   # all ignored: loss 0, no NaN

    # Rows that are contiguous but strided (one group's logits out of (N, G, K)) are read
    # in place; anything else is copied once.
    z = logits if logits.strides[1] == logits.itemsize else np.ascontiguousarray(logits)
    p = np.empty(z.shape, z.dtype)
    nll = np.empty(z.shape[0], z.dtype)
    _forward_kernel(z, safe_t.astype(np.int64, copy=False), z.dtype == np.float32, p, nll)
    loss = np.sum(w_norm * nll)
    return logits.dtype.type(loss), CrossEntropyCache(p, targets, w_norm.astype(logits.dtype))


def cross_entropy_backward(dloss, cache: CrossEntropyCache) -> CrossEntropyGrads:
    """dlogits[n] = dloss * w_norm[n] * (p[n] - onehot(t_n)); ignored rows get 0."""
    g = check_scalar_cotangent("dloss", dloss)
    p, targets, w_norm = cache
    safe_t = np.where(w_norm != 0, targets, 0).astype(np.int64, copy=False)
    dlogits = np.empty_like(p)
    _backward_kernel(p.dtype.type(g), p, safe_t, w_norm, dlogits)
    return CrossEntropyGrads(dlogits)
