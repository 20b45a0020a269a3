"""Numba twin of LayerNorm over the last axis (``rwref.nn.layer_norm``), one pass per row.

Same maths and the same cache as the reference (xhat, rstd, gamma, axes):

    mu = mean(x),  var = mean((x - mu)^2),  r = 1 / sqrt(var + eps),  xhat = (x - mu) r
    y  = gamma xhat + beta
    dx = r (g - mean(g) - xhat mean(g xhat)),  g = dy gamma
    dgamma = sum_rows dy xhat,   dbeta = sum_rows dy

The reference takes ~10 NumPy passes over the (rows, C) array for forward and
backward together; here each row is read once in the forward and once in the
backward. Rows run in parallel chunks; dgamma and dbeta are summed per chunk and
the chunk sums added at the end, so the sums are in a different order than NumPy's
(equal to rounding; ``tests/nn/fast/test_layer_norm.py``). Only the last axis is
supported: that is the world model's case (channels of a token).
"""

from __future__ import annotations

import numba
import numpy as np

from ...core.checks import check_array
from ..layer_norm import LayerNormCache, LayerNormGrads

__all__ = ["layer_norm_forward", "layer_norm_backward"]

_ROWS = 64            # rows per parallel chunk


@numba.njit(parallel=True, cache=True, fastmath=True)
def _forward_kernel(x, gamma, beta, eps, y, xhat, rstd):
    n, C = x.shape
    zero = x.dtype.type(0)
    inv_c = x.dtype.type(1.0 / C)
    for chunk in numba.prange((n + _ROWS - 1) // _ROWS):
        for i in range(chunk * _ROWS, min(n, (chunk + 1) * _ROWS)):
            xi, hi, yi = x[i], xhat[i], y[i]
            s = zero
            for c in range(C):
                s += xi[c]
            mu = s * inv_c
            v = zero
            for c in range(C):
                d = xi[c] - mu
                v += d * d
            r = x.dtype.type(1.0) / np.sqrt(v * inv_c + eps)
            rstd[i] = r
            for c in range(C):
                h = (xi[c] - mu) * r
                hi[c] = h
                yi[c] = h * gamma[c] + beta[c]


@numba.njit(parallel=True, cache=True, fastmath=True)
def _backward_kernel(dy, xhat, rstd, gamma, dx, dgamma_parts, dbeta_parts):
    n, C = dy.shape
    zero = dy.dtype.type(0)
    inv_c = dy.dtype.type(1.0 / C)
    for chunk in numba.prange((n + _ROWS - 1) // _ROWS):
        dg, db = dgamma_parts[chunk], dbeta_parts[chunk]
        for c in range(C):
            dg[c] = zero
            db[c] = zero
        for i in range(chunk * _ROWS, min(n, (chunk + 1) * _ROWS)):
            gi, hi, di = dy[i], xhat[i], dx[i]
            sg = zero
            sgx = zero
            for c in range(C):
                g = gi[c] * gamma[c]
                sg += g
                sgx += g * hi[c]
                dg[c] += gi[c] * hi[c]
                db[c] += gi[c]
            mg, mgx, r = sg * inv_c, sgx * inv_c, rstd[i]
            for c in range(C):
                di[c] = r * (gi[c] * gamma[c] - mg - hi[c] * mgx)


def layer_norm_forward(x: np.ndarray, gamma: np.ndarray, beta: np.ndarray, axes=(-1,),
                       eps: float = 1e-5):
    """LayerNorm over the last axis. x (..., C), gamma, beta (C,) -> (y like x, LayerNormCache)."""
    if tuple(axes) not in ((-1,), (x.ndim - 1,)):
        raise ValueError(f"layer_norm (numba): only the last axis is supported, got axes={axes}")
    dims = check_array("x", x, (None,) * (x.ndim - 1) + ("C",))
    check_array("gamma", gamma, ("C",), dims)
    check_array("beta", beta, ("C",), dims)
    if not eps > 0:
        raise ValueError(f"layer_norm: eps must be > 0, got {eps}")
    if x.dtype not in (np.float32, np.float64) or gamma.dtype != x.dtype or beta.dtype != x.dtype:
        raise TypeError(f"layer_norm (numba): x, gamma, beta must share a float32/float64 dtype, "
                        f"got {x.dtype}, {gamma.dtype}, {beta.dtype}")
    x2 = np.ascontiguousarray(x).reshape(-1, x.shape[-1])
    if x2.shape[0] == 0 or x2.shape[1] == 0:
        raise ValueError(f"x: layer_norm over the last axis of shape {x.shape} is empty")
    y, xhat = np.empty_like(x2), np.empty_like(x2)
    rstd = np.empty(x2.shape[0], x.dtype)
    _forward_kernel(x2, gamma, beta, x.dtype.type(eps), y, xhat, rstd)
    cache = LayerNormCache(xhat.reshape(x.shape), rstd.reshape(x.shape[:-1] + (1,)), gamma,
                           (x.ndim - 1,))
    return y.reshape(x.shape), cache


def layer_norm_backward(dy: np.ndarray, cache: LayerNormCache) -> LayerNormGrads:
    """dy like x -> LayerNormGrads(dx, dgamma (C,), dbeta (C,))."""
    xhat, rstd, gamma, axes = cache
    check_array("dy", dy, xhat.shape, finite=False)
    C = xhat.shape[-1]
    dy2 = np.ascontiguousarray(dy, dtype=xhat.dtype).reshape(-1, C)
    dx = np.empty_like(dy2)
    chunks = (dy2.shape[0] + _ROWS - 1) // _ROWS
    dgamma_parts = np.empty((chunks, C), xhat.dtype)
    dbeta_parts = np.empty((chunks, C), xhat.dtype)
    _backward_kernel(dy2, xhat.reshape(-1, C), rstd.reshape(-1), gamma, dx, dgamma_parts,
                     dbeta_parts)
    return LayerNormGrads(dx.reshape(xhat.shape), dgamma_parts.sum(axis=0), dbeta_parts.sum(axis=0))
