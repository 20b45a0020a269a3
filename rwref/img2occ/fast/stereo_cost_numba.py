"""Numba twin of the temporal stereo matching cost (``rwref.img2occ.stereo_cost``).

Same functions, signatures, maths and entry checks as the reference (read its
docstring for the geometry, the cost and the hand-derived backward); the cache is
this file's own (it holds what the kernels need, not the sampler's matrices). What
differs is only how it is computed:

* forward: one parallel task per (camera, depth). Per current pixel the task
  computes the warp (u', v') in float64, in exactly the reference's order of
  operations (r per row and column and t / d per depth are computed once, the
  same values) and without fastmath, so the validity mask is bit-identical; then
  it reads the 4 bilinear corners of the previous features and takes the channel
  dot product with the current pixel's features, without ever storing the warped
  volume (V, C, D, H, W);
* backward: the warp is recomputed (it is cheap; the cache stays small). The
  scatter-add into dfeat_prev would race between tasks, so the D depths are cut
  into S = min(D, 4) fixed slices, each (camera, slice) task accumulates into its
  own buffer, and the S buffers are summed at the end. The slicing does not depend
  on the thread count, so the result is deterministic.

Features are read channels-last (V, H, W, C), so a corner's C channels are
contiguous. Sums run in float64 for both dtypes; the outputs are cast to the
features' dtype. Agreement with the reference is to rounding
(``tests/img2occ/fast/test_stereo_cost_numba.py``).
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from ...core.checks import check_array
from ..stereo_cost import NEAR_STEREO, StereoCostGrads, check_stereo_inputs

__all__ = ["stereo_cost_forward", "stereo_cost_backward", "StereoCostNumbaCache"]

_SLICES = 4            # depth slices of the backward's private scatter buffers


class StereoCostNumbaCache(NamedTuple):
    feat_cur: np.ndarray    # (V, H, W, C) channels-last copy
    feat_prev: np.ndarray   # (V, H, W, C) channels-last copy
    K: np.ndarray           # (V, 3, 3) float64
    T: np.ndarray           # (V, 4, 4) float64
    depths: np.ndarray      # (D,) float64
    near: float
    valid: np.ndarray       # (V, D, H, W) bool


@numba.njit(cache=True)
def _cell(Tv, fx, fy, rx, ry, u, v, tx_d, ty_d, tz_d, d, near, H, W):
    """(ok, i0, j0, i1, j1, a, b) of the pixel at (u, v) = (j + 0.5, i + 0.5) at depth d.

    The reference's warp (``stereo_warp_coords``) in its order of operations, with the
    per-pixel r = (rx, ry) and the per-depth t / d = (tx_d, ty_d, tz_d) computed once by
    the caller; then ``rwref.nn.bilinear``'s validity and cell rule.
    """
    ax = Tv[0, 0] * rx + Tv[0, 1] * ry + Tv[0, 2]
    ay = Tv[1, 0] * rx + Tv[1, 1] * ry + Tv[1, 2]
    az = Tv[2, 0] * rx + Tv[2, 1] * ry + Tv[2, 2]
    den = az + tz_d
    if not d * den > near:
        return False, 0, 0, 0, 0, 0.0, 0.0
    up = u + fx * ((ax + tx_d) / den - rx)
    vp = v + fy * ((ay + ty_d) / den - ry)
    if not (up >= 0.5 and up <= W - 0.5 and vp >= 0.5 and vp <= H - 0.5):
        return False, 0, 0, 0, 0, 0.0, 0.0
    x = up - 0.5
    y = vp - 0.5
    # floor, except that the last centre line uses the cell to its left (weight 1)
    j0 = min(max(int(np.floor(x)), 0), max(W - 2, 0))
    i0 = min(max(int(np.floor(y)), 0), max(H - 2, 0))
    return True, i0, j0, min(i0 + 1, H - 1), min(j0 + 1, W - 1), x - j0, y - i0


@numba.njit(cache=True)
def _rays(Kv, H, W):
    """r = K^-1 [u, v, 1] per column (rx (W,)) and per row (ry (H,)), as the reference."""
    rx = np.empty(W)
    ry = np.empty(H)
    for j in range(W):
        rx[j] = (j + 0.5 - Kv[0, 2]) / Kv[0, 0]
    for i in range(H):
        ry[i] = (i + 0.5 - Kv[1, 2]) / Kv[1, 1]
    return rx, ry


@numba.njit(parallel=True, cache=True)
def _forward_kernel(fc, fp, K, T, depths, near, cost, valid):
    V, H, W, C = fc.shape
    D = depths.shape[0]
    for task in numba.prange(V * D):
        v, k = task // D, task % D
        Tv, d = T[v], depths[k]
        fx, fy = K[v, 0, 0], K[v, 1, 1]
        rx, ry = _rays(K[v], H, W)
        tx_d, ty_d, tz_d = Tv[0, 3] / d, Tv[1, 3] / d, Tv[2, 3] / d
        for i in range(H):
            for j in range(W):
                ok, i0, j0, i1, j1, a, b = _cell(Tv, fx, fy, rx[j], ry[i], j + 0.5, i + 0.5,
                                                 tx_d, ty_d, tz_d, d, near, H, W)
                valid[v, k, i, j] = ok
                if not ok:
                    cost[v, k, i, j] = 0.0
                    continue
                w00, w01 = (1 - a) * (1 - b), a * (1 - b)
                w10, w11 = (1 - a) * b, a * b
                cur, p00, p01 = fc[v, i, j], fp[v, i0, j0], fp[v, i0, j1]
                p10, p11 = fp[v, i1, j0], fp[v, i1, j1]
                s = 0.0
                for c in range(C):
                    s += cur[c] * (w00 * p00[c] + w01 * p01[c] + w10 * p10[c] + w11 * p11[c])
                cost[v, k, i, j] = s / C


@numba.njit(parallel=True, cache=True)
def _backward_kernel(g, fc, fp, K, T, depths, near, dcur_s, dprev_s):
    """g (V, D, H, W) = dcost / C; dcur_s, dprev_s (V, S, H, W, C) zeroed, one slot per slice."""
    V, H, W, C = fc.shape
    D = depths.shape[0]
    S = dcur_s.shape[1]
    for task in numba.prange(V * S):
        v, s = task // S, task % S
        dcur, dprev = dcur_s[v, s], dprev_s[v, s]
        Tv = T[v]
        fx, fy = K[v, 0, 0], K[v, 1, 1]
        rx, ry = _rays(K[v], H, W)
        for k in range(s * D // S, (s + 1) * D // S):
            d = depths[k]
            tx_d, ty_d, tz_d = Tv[0, 3] / d, Tv[1, 3] / d, Tv[2, 3] / d
            for i in range(H):
                for j in range(W):
                    ok, i0, j0, i1, j1, a, b = _cell(Tv, fx, fy, rx[j], ry[i], j + 0.5, i + 0.5,
                                                     tx_d, ty_d, tz_d, d, near, H, W)
                    if not ok:
                        continue
                    gk = g[v, k, i, j]
                    w00, w01 = (1 - a) * (1 - b), a * (1 - b)
                    w10, w11 = (1 - a) * b, a * b
                    cur, dc = fc[v, i, j], dcur[i, j]
                    p00, p01, p10, p11 = fp[v, i0, j0], fp[v, i0, j1], fp[v, i1, j0], fp[v, i1, j1]
                    q00, q01, q10, q11 = dprev[i0, j0], dprev[i0, j1], dprev[i1, j0], dprev[i1, j1]
                    for c in range(C):
                        # dfeat_cur: g times the warped sample; dfeat_prev: A^T of g feat_cur
                        dc[c] += gk * (w00 * p00[c] + w01 * p01[c] + w10 * p10[c] + w11 * p11[c])
                        gf = gk * cur[c]
                        q00[c] += w00 * gf
                        q01[c] += w01 * gf
                        q10[c] += w10 * gf
                        q11[c] += w11 * gf


def stereo_cost_forward(feat_cur: np.ndarray, feat_prev: np.ndarray, K: np.ndarray,
                        T_prev_from_cur: np.ndarray, depths: np.ndarray,
                        near: float = NEAR_STEREO):
    """feat_cur, feat_prev (V, C, H, W); K (V, 3, 3); T_prev_from_cur (V, 4, 4); depths (D,)
    -> ((cost (V, D, H, W), valid (V, D, H, W) bool), StereoCostNumbaCache)."""
    dims = check_stereo_inputs(feat_cur, feat_prev, K, T_prev_from_cur, depths, near)
    V, H, W, D = dims["V"], dims["H"], dims["W"], dims["D"]
    fc = np.ascontiguousarray(feat_cur.transpose(0, 2, 3, 1))
    fp = np.ascontiguousarray(feat_prev.transpose(0, 2, 3, 1))
    K64 = np.ascontiguousarray(K, np.float64)
    T64 = np.ascontiguousarray(T_prev_from_cur, np.float64)
    d64 = np.ascontiguousarray(depths, np.float64)
    cost = np.empty((V, D, H, W), feat_cur.dtype)
    valid = np.empty((V, D, H, W), np.bool_)
    _forward_kernel(fc, fp, K64, T64, d64, float(near), cost, valid)
    return (cost, valid), StereoCostNumbaCache(fc, fp, K64, T64, d64, float(near), valid)


def stereo_cost_backward(dcost: np.ndarray, cache: StereoCostNumbaCache) -> StereoCostGrads:
    """dcost (V, D, H, W) -> StereoCostGrads(dfeat_cur, dfeat_prev), each (V, C, H, W)."""
    fc, fp, K, T, depths, near, _ = cache
    V, H, W, C = fc.shape
    D = depths.shape[0]
    check_array("dcost", dcost, (V, D, H, W), finite=False)
    S = min(D, _SLICES)
    dcur_s = np.zeros((V, S, H, W, C))
    dprev_s = np.zeros((V, S, H, W, C))
    g = np.ascontiguousarray(dcost, np.float64) / C
    _backward_kernel(g, fc, fp, K, T, depths, near, dcur_s, dprev_s)
    to_chw = lambda x: np.ascontiguousarray(x.sum(axis=1).transpose(0, 3, 1, 2),  # noqa: E731
                                            dtype=fc.dtype)
    return StereoCostGrads(to_chw(dcur_s), to_chw(dprev_s))
