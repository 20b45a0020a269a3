"""Numba twin of GroupNorm (``rwref.nn.group_norm``), one pass per group and direction.

Same maths and the same cache (xhat, rstd, mean, gamma, groups) as the reference. x
(B, C, *spatial) is viewed as (B, C, S) with S = prod(spatial); group g of sample b is
the C/G consecutive channels c = g C/G .. (g+1) C/G - 1, M = (C/G) S entries:

    mu, var over the group,  r = 1 / sqrt(var + eps),  xhat = (x - mu) r
    y[b, c, s] = gamma[c] xhat[b, c, s] + beta[c]
    dx = r (g - mean(g) - xhat mean(g xhat)),  g = dy gamma[c]     (means over the group)
    dgamma[c] = sum_{b, s} dy xhat,   dbeta[c] = sum_{b, s} dy

The (b, g) groups run in parallel. Sums run in float64 inside a group (a group of the
tokenizer holds up to ~10^5 entries, where a float32 running sum would lose digits),
per (b, c) for dgamma and dbeta, and those partial sums are added over b at the end,
so the results equal the reference to rounding (``tests/nn/fast/test_group_norm.py``).
"""

from __future__ import annotations

import numba
import numpy as np

from ...core.checks import check_array
from ..group_norm import GroupNormCache, GroupNormGrads, check_group_norm_inputs

__all__ = ["group_norm_forward", "group_norm_backward"]


@numba.njit(parallel=True, cache=True, fastmath=True)
def _forward_kernel(x, gamma, beta, groups, eps, y, xhat, mean, rstd):
    B, C, S = x.shape
    cg = C // groups
    inv_m = 1.0 / (cg * S)
    for bg in numba.prange(B * groups):
        b, g = bg // groups, bg % groups
        s1 = 0.0
        for c in range(g * cg, (g + 1) * cg):
            xc = x[b, c]
            for s in range(S):
                s1 += xc[s]
        mu = s1 * inv_m
        s2 = 0.0
        for c in range(g * cg, (g + 1) * cg):
            xc = x[b, c]
            for s in range(S):
                d = xc[s] - mu
                s2 += d * d
        r = 1.0 / np.sqrt(s2 * inv_m + eps)
        mean[b, g] = mu
        rstd[b, g] = r
        for c in range(g * cg, (g + 1) * cg):
            xc, hc, yc = x[b, c], xhat[b, c], y[b, c]
            muc, rc, gc, bc = xc.dtype.type(mu), xc.dtype.type(r), gamma[c], beta[c]
            for s in range(S):
                h = (xc[s] - muc) * rc
                hc[s] = h
                yc[s] = h * gc + bc


@numba.njit(parallel=True, cache=True, fastmath=True)
def _backward_kernel(dy, xhat, rstd, gamma, groups, dx, dgamma_b, dbeta_b):
    B, C, S = dy.shape
    cg = C // groups
    inv_m = 1.0 / (cg * S)
    for bg in numba.prange(B * groups):
        b, g = bg // groups, bg % groups
        sg = 0.0
        sgx = 0.0
        for c in range(g * cg, (g + 1) * cg):
            dc, hc = dy[b, c], xhat[b, c]
            sd = 0.0
            sdx = 0.0
            for s in range(S):
                sd += dc[s]
                sdx += dc[s] * hc[s]
            dbeta_b[b, c] = sd
            dgamma_b[b, c] = sdx
            sg += gamma[c] * sd             # sum of g = dy gamma over the group
            sgx += gamma[c] * sdx           # sum of g xhat
        mg = sg * inv_m
        mgx = sgx * inv_m
        r = rstd[b, g]
        for c in range(g * cg, (g + 1) * cg):
            dc, hc, oc = dy[b, c], xhat[b, c], dx[b, c]
            t = dc.dtype
            a, m1, m2 = t.type(r) * gamma[c], t.type(r * mg), t.type(r * mgx)
            for s in range(S):
                oc[s] = a * dc[s] - m1 - hc[s] * m2


def group_norm_forward(x: np.ndarray, gamma: np.ndarray, beta: np.ndarray, groups: int,
                       eps: float = 1e-5):
    """GroupNorm. x (B, C, *spatial), gamma (C,), beta (C,) -> (y like x, GroupNormCache)."""
    check_group_norm_inputs(x, gamma, beta, groups, eps)
    if x.dtype not in (np.float32, np.float64) or gamma.dtype != x.dtype or beta.dtype != x.dtype:
        raise TypeError(f"group_norm (numba): x, gamma, beta must share a float32/float64 "
                        f"dtype, got {x.dtype}, {gamma.dtype}, {beta.dtype}")
    B, C = x.shape[:2]
    x3 = np.ascontiguousarray(x).reshape(B, C, -1)
    if x3.shape[-1] == 0:
        raise ValueError(f"x: group_norm needs a non-empty spatial extent, got shape {x.shape}")
    y, xhat = np.empty_like(x3), np.empty_like(x3)
    mean = np.empty((B, groups), x.dtype)
    rstd = np.empty((B, groups), x.dtype)
    _forward_kernel(x3, gamma, beta, int(groups), float(eps), y, xhat, mean, rstd)
    return y.reshape(x.shape), GroupNormCache(xhat.reshape(x.shape), rstd, mean, gamma, groups)


def group_norm_backward(dy: np.ndarray, cache: GroupNormCache) -> GroupNormGrads:
    """dy like x -> GroupNormGrads(dx, dgamma (C,), dbeta (C,))."""
    xhat, rstd, _, gamma, groups = cache
    check_array("dy", dy, xhat.shape, finite=False)
    B, C = xhat.shape[:2]
    dy3 = np.ascontiguousarray(dy, dtype=xhat.dtype).reshape(B, C, -1)
    dx = np.empty_like(dy3)
    dgamma_b = np.empty((B, C), np.float64)
    dbeta_b = np.empty((B, C), np.float64)
    _backward_kernel(dy3, xhat.reshape(B, C, -1), rstd, gamma, int(groups), dx, dgamma_b, dbeta_b)
    dtype = xhat.dtype
    return GroupNormGrads(dx.reshape(xhat.shape), dgamma_b.sum(axis=0).astype(dtype),
                          dbeta_b.sum(axis=0).astype(dtype))
