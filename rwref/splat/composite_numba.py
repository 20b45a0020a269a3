"""Alpha compositing, Eq. 4-5: the parallel Numba kernel.

Same contract as :mod:`rwref.splat.composite_numpy` (the reference a reader
studies; its docstring has the maths and the non-differentiable points): the
same signature, the same ``CompositeCache`` (a cache from either backend feeds
either backward) and the same numbers up to the order of floating-point sums.

Parallel layout
---------------
* ``prange`` over tiles. Each tile is independent in the forward. Tiles are
  visited in an interleaved order (even tiles, then odd tiles, ...) because
  Numba splits a ``prange`` into equal contiguous chunks, one per thread:
  without the interleaving, the thread that gets the lower half of the image
  (the ground, where most Gaussians are) would do most of the work.
* Each tile first gathers its Gaussians' parameters into a small contiguous
  array (one row per tile-list entry), then loops pixel by pixel, front to
  back (forward) or back to front from ``last_count`` (backward).
* Backward race-freedom: the gradient of tile-list entry m is accumulated in
  row m of a per-intersection array ``rows`` (M, 7 + C). Every row belongs to
  exactly one tile, hence to one thread. A serial pass then adds the rows into
  the per-Gaussian gradients (in tile order, like the reference).
* A cheap exact test skips most far-away pairs without an ``exp``:
  alpha < 1/255 for sure when sigma > log(255 o) + 1e-3 (the 1e-3 margin is far
  above rounding), so the result is unchanged.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

from .composite_numpy import (ALPHA_MAX, ALPHA_MIN, T_MIN, CompositeCache, CompositeGrads,
                              CompositeOutputs, check_composite_cotangents, prepare_composite)
from .tiles import TILE_SIZE

__all__ = ["composite_forward", "composite_backward"]

_CUT_MARGIN = 1e-3
# Columns of the gathered per-entry parameters.
_MX, _MY, _CA, _CB, _CC, _OP, _CUT, _DEPTH = range(8)
_NPARAM = 8


def _interleaved_tile_order(num_tiles: int) -> np.ndarray:
    """Tiles 0, k, 2k, ..., 1, k+1, ... so each thread's chunk samples the whole image."""
    k = max(1, numba.get_num_threads())
    return np.concatenate([np.arange(w, num_tiles, k) for w in range(k)]).astype(np.int64)


def _sigma_cut(opacities: np.ndarray) -> np.ndarray:
    """Per-Gaussian sigma beyond which alpha < 1/255 surely (float64, -inf if o = 0)."""
    with np.errstate(divide="ignore"):
        return np.log(255.0 * opacities.astype(np.float64)) + _CUT_MARGIN


@njit(cache=True, inline="always")
def _gather(params_out, ids, start, end, means2d, conics, opacities, cut, depths):
    for m in range(end - start):
        g = ids[start + m]
        params_out[m, _MX] = means2d[g, 0]
        params_out[m, _MY] = means2d[g, 1]
        params_out[m, _CA] = conics[g, 0]
        params_out[m, _CB] = conics[g, 1]
        params_out[m, _CC] = conics[g, 2]
        params_out[m, _OP] = opacities[g]
        params_out[m, _CUT] = cut[g]
        params_out[m, _DEPTH] = depths[g]


@njit(parallel=True, cache=True)
def _forward_kernel(tile_order, offsets, ids, tiles_x, tile_size, width, height, means2d, conics,
                    opacities, cut, colors, depths, background, consts,
                    image, depth_img, T_final, last_count, n_visited):
    half, one, alpha_max, alpha_min, t_min = consts[0], consts[1], consts[2], consts[3], consts[4]
    dt = means2d.dtype.type
    C = colors.shape[1]
    for k in prange(tile_order.shape[0]):
        t = tile_order[k]
        ty = t // tiles_x
        tx = t - ty * tiles_x
        start, end = offsets[t], offsets[t + 1]
        L = end - start
        par = np.empty((L, _NPARAM), means2d.dtype)
        _gather(par, ids, start, end, means2d, conics, opacities, cut, depths)
        col = np.empty((L, C), means2d.dtype)
        for m in range(L):
            for ch in range(C):
                col[m, ch] = colors[ids[start + m], ch]
        S = np.empty(C, means2d.dtype)
        y1 = min(ty * tile_size + tile_size, height)
        x1 = min(tx * tile_size + tile_size, width)
        for py in range(ty * tile_size, y1):
            pyc = dt(py + 0.5)
            for px in range(tx * tile_size, x1):
                pxc = dt(px + 0.5)
                T = one
                D = dt(0.0)
                for ch in range(C):
                    S[ch] = 0.0
                last = 0
                visited = 0
                for m in range(L):
                    visited = m + 1
                    dx = pxc - par[m, _MX]
                    dy = pyc - par[m, _MY]
                    sigma = half * (par[m, _CA] * dx * dx + par[m, _CC] * dy * dy) \
                        + par[m, _CB] * dx * dy
                    if not (sigma >= 0.0) or sigma > par[m, _CUT]:
                        continue
                    G = dt(np.exp(-np.float64(sigma)))
                    alpha = par[m, _OP] * G
                    if alpha > alpha_max:
                        alpha = alpha_max
                    if not (alpha >= alpha_min):
                        continue
                    next_T = T * (one - alpha)
                    if next_T <= t_min:
                        break
                    vis = alpha * T
                    for ch in range(C):
                        S[ch] += vis * col[m, ch]
                    D += vis * par[m, _DEPTH]
                    T = next_T
                    last = m + 1
                for ch in range(C):
                    image[py, px, ch] = S[ch] + T * background[ch]
                depth_img[py, px] = D
                T_final[py, px] = T
                last_count[py, px] = last
                n_visited[py, px] = visited


@njit(parallel=True, cache=True)
def _backward_kernel(tile_order, offsets, ids, tiles_x, tile_size, width, height, means2d, conics,
                     opacities, cut, colors, depths, background, consts, T_final, last_count,
                     dimage, ddepth, dalpha, rows):
    half, one, alpha_max, alpha_min = consts[0], consts[1], consts[2], consts[3]
    dt = means2d.dtype.type
    C = colors.shape[1]
    for k in prange(tile_order.shape[0]):
        t = tile_order[k]
        ty = t // tiles_x
        tx = t - ty * tiles_x
        start, end = offsets[t], offsets[t + 1]
        L = end - start
        par = np.empty((L, _NPARAM), means2d.dtype)
        _gather(par, ids, start, end, means2d, conics, opacities, cut, depths)
        col = np.empty((L, C), means2d.dtype)
        for m in range(L):
            for ch in range(C):
                col[m, ch] = colors[ids[start + m], ch]
        y1 = min(ty * tile_size + tile_size, height)
        x1 = min(tx * tile_size + tile_size, width)
        for py in range(ty * tile_size, y1):
            pyc = dt(py + 0.5)
            for px in range(tx * tile_size, x1):
                n = last_count[py, px]
                if n == 0:
                    continue
                pxc = dt(px + 0.5)
                T = T_final[py, px]
                dD = ddepth[py, px]
                dot_bg = dt(0.0)
                for ch in range(C):
                    dot_bg = dot_bg + dimage[py, px, ch] * background[ch]
                B = (dot_bg - dalpha[py, px]) * T
                for m in range(n - 1, -1, -1):
                    dx = pxc - par[m, _MX]
                    dy = pyc - par[m, _MY]
                    a = par[m, _CA]
                    b = par[m, _CB]
                    c = par[m, _CC]
                    sigma = half * (a * dx * dx + c * dy * dy) + b * dx * dy
                    if not (sigma >= 0.0) or sigma > par[m, _CUT]:
                        continue
                    G = dt(np.exp(-np.float64(sigma)))
                    raw = par[m, _OP] * G
                    alpha = raw
                    if alpha > alpha_max:
                        alpha = alpha_max
                    if not (alpha >= alpha_min):
                        continue
                    one_minus = one - alpha
                    T_before = T / one_minus
                    vis = alpha * T_before
                    gval = dD * par[m, _DEPTH]
                    for ch in range(C):
                        gval = gval + dimage[py, px, ch] * col[m, ch]
                    dal = gval * T_before - B / one_minus
                    B = B + gval * vis
                    T = T_before
                    r = start + m
                    rows[r, 6] += dD * vis
                    for ch in range(C):
                        rows[r, 7 + ch] += dimage[py, px, ch] * vis
                    if raw <= alpha_max:
                        rows[r, 5] += dal * G
                        dsig = -dal * raw
                        rows[r, 2] += dsig * half * dx * dx
                        rows[r, 3] += dsig * dx * dy
                        rows[r, 4] += dsig * half * dy * dy
                        rows[r, 0] += -dsig * (a * dx + b * dy)
                        rows[r, 1] += -dsig * (b * dx + c * dy)


@njit(cache=True)
def _reduce_rows(ids, rows, out):
    """out[ids[m]] += rows[m] in entry order (serial: no two writers)."""
    for m in range(ids.shape[0]):
        g = ids[m]
        for j in range(rows.shape[1]):
            out[g, j] += rows[m, j]


def _consts_array(dtype) -> np.ndarray:
    return np.array([0.5, 1.0, ALPHA_MAX, ALPHA_MIN, T_MIN], dtype=dtype)


def composite_forward(means2d, conics, opacities, colors, depths, radii, width: int, height: int,
                      background, tile_size: int = TILE_SIZE):
    """Eq. 4-5, parallel over tiles. Same contract as composite_numpy.composite_forward."""
    (means2d, conics, opacities, colors, depths, background), bins = prepare_composite(
        means2d, conics, opacities, colors, depths, radii, width, height, background, tile_size)
    dt = means2d.dtype
    C = colors.shape[1]
    image = np.empty((height, width, C), dt)
    depth = np.empty((height, width), dt)
    T_final = np.empty((height, width), dt)
    last_count = np.empty((height, width), np.int32)
    n_visited = np.empty((height, width), np.int32)
    _forward_kernel(_interleaved_tile_order(bins.num_tiles), bins.tile_offsets, bins.flatten_ids,
                    bins.tiles_x, bins.tile_size, int(width), int(height), means2d, conics,
                    opacities, _sigma_cut(opacities).astype(dt), colors, depths, background,
                    _consts_array(dt), image, depth, T_final, last_count, n_visited)
    out = CompositeOutputs(image, depth, (dt.type(1.0) - T_final).astype(dt))
    cache = CompositeCache(means2d, conics, opacities, colors, depths, background, bins,
                           T_final, last_count, n_visited, int(width), int(height))
    return out, cache


def composite_backward(dimage, ddepth, dalpha, cache: CompositeCache) -> CompositeGrads:
    """Back to front from T_final, parallel over tiles, race-free (per-entry rows)."""
    dimage, ddepth, dalpha = check_composite_cotangents(dimage, ddepth, dalpha, cache)
    bins, dt = cache.bins, cache.means2d.dtype
    N, C = cache.colors.shape
    rows = np.zeros((bins.flatten_ids.shape[0], 7 + C), dt)
    _backward_kernel(_interleaved_tile_order(bins.num_tiles), bins.tile_offsets,
                     bins.flatten_ids, bins.tiles_x, bins.tile_size, cache.width, cache.height,
                     cache.means2d, cache.conics, cache.opacities,
                     _sigma_cut(cache.opacities).astype(dt), cache.colors, cache.depths,
                     cache.background, _consts_array(dt), cache.T_final, cache.last_count,
                     dimage, ddepth, dalpha, rows)
    out = np.zeros((N, 7 + C), dt)
    _reduce_rows(bins.flatten_ids, rows, out)
    return CompositeGrads(out[:, 0:2].copy(), out[:, 2:5].copy(), out[:, 5].copy(),
                          out[:, 7:].copy(), out[:, 6].copy())
