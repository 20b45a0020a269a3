"""Alpha compositing, Eq. 4-5: the parallel Numba kernel.

Same contract as :mod:`rwref.splat.composite_numpy` (the reference a reader
studies; its docstring has the maths and the non-differentiable points): the
same signature, the same ``CompositeCache`` (a cache from either backend feeds
either backward) and the same numbers up to the order of floating-point sums
(the discrete decisions agree exactly, see ``exp_neg``).

Layout (what makes it fast, none of it changes a result)
--------------------------------------------------------
* Each of k threads gets an interleaved share of the tiles (0, k, 2k, ...; 1, k+1,
  ...): the forward's ``prange`` is over these k workers, the backward's over the
  tiles in that order, which Numba splits into the same k chunks. Otherwise the
  thread with the lower half of the image (the ground) would do most of the work.
* The tiles are binned by the Numba counting sort of ``tiles_numba`` (the same
  bins as the NumPy ``tiles.bin_gaussians``, 2.4-3.0x faster in ``rwref bench splat``).
* Within a tile, like the reference: Gaussian outer (front to back, or back to
  front in the backward), pixel inner, with per-pixel state (T, S, D, done).
* In the forward a Gaussian only visits the pixels of a box around its mean
  outside of which alpha < 1/255 for sure (``pixel_box.cut_and_box``), and among
  those only the pixels that have not stopped, kept per pixel row in a compact
  list. The pixels with sigma <= cut are collected first; their G = exp(-sigma)
  are then evaluated in one branch-free batch (``exp_neg_scalar`` is a long chain of
  multiply-adds, and a batch is a loop LLVM vectorises; in float32 the polynomial is
  half as long and a register holds twice the lanes), and only then composited.
* The forward gathers its entries' parameters into small contiguous arrays, 32
  entries at a time as it reaches them: most entries of a busy tile come after all
  its pixels have stopped and are never gathered. Pixel indices are kept unsigned, so
  Numba adds no negative-index wraparound test to the per-pixel state's loads.
* The forward writes down every pair it composites, (pixel, G), per tile-list
  entry (``pair_list``). The backward walks those lists back to front and does
  no search and no exp at all: it visits exactly the composited pairs.
* Backward race-freedom: each tile-list entry with composited pairs owns one row
  of an array ``rows`` (entries with pairs, 7 + C): [dmean_x, dmean_y, da, db, dc,
  dopacity, ddepth, dcolors...] (``entry_rows``). Every row belongs to exactly one
  tile, hence to one thread. Then ``entry_rows.reduce_rows`` adds the rows into the
  per-Gaussian gradients, each Gaussian's in tile order, so the result does not
  depend on the number of threads.
* The colour channels are padded with zeros to a multiple of 8 inside each tile
  (C = 18 -> 24), so the colour loops run in whole SIMD vectors. In the forward the
  depth is one more channel of that padding (column C), accumulated by the same loop.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

from .composite_numpy import (ALPHA_MAX, ALPHA_MIN, T_MIN, CompositeCache, CompositeGrads,
                              CompositeOutputs, check_composite_cotangents, check_out,
                              prepare_composite)
from .composite_numba_backward import backward_kernel_parallel, backward_kernel_serial
from .entry_rows import reduce_rows
from .exp_neg_numba import exp_neg_batch, exp_neg_numba
from .pair_list import allocate_pairs, compact_pairs
from .pixel_box import cut_and_box_numba
from .pixel_box import pixel_range as _pixel_range
from .tiles import TILE_SIZE
from .tiles_numba import bin_gaussians_numba

__all__ = ["composite_forward", "composite_backward", "exp_neg_numba"]

# Columns of the gathered per-entry parameters.
_MX, _MY, _CA, _CB, _CC, _OP, _CUT, _HX, _HY = range(9)
_NPARAM = 9
GATHER_BLOCK = 32   # tile-list entries gathered at a time by the forward


def _interleaved_tile_order(num_tiles: int, k: int | None = None) -> np.ndarray:
    """Tiles 0, k, 2k, ..., 1, k+1, ... so each thread's chunk samples the whole image
    (k = the number of threads unless given)."""
    k = max(1, numba.get_num_threads() if k is None else k)
    return np.concatenate([np.arange(w, num_tiles, k) for w in range(k)]).astype(np.int64)


@njit(cache=True, inline="always")
def _gather(par, col, ids, start, end, means2d, conics, opacities, cut, depths, hx, hy, colors):
    """Entries start..end-1 of the tile list into rows 0.. of par and col (the colours,
    then the depth, then zeros up to col's padded width)."""
    for m in range(end - start):
        g = ids[start + m]
        par[m, _MX] = means2d[g, 0]
        par[m, _MY] = means2d[g, 1]
        par[m, _CA] = conics[g, 0]
        par[m, _CB] = conics[g, 1]
        par[m, _CC] = conics[g, 2]
        par[m, _OP] = opacities[g]
        par[m, _CUT] = cut[g]
        par[m, _HX] = hx[g]
        par[m, _HY] = hy[g]
        for ch in range(colors.shape[1]):
            col[m, ch] = colors[g, ch]
        col[m, colors.shape[1]] = depths[g]      # the depth rides as channel C (see below)
        for ch in range(colors.shape[1] + 1, col.shape[1]):
            col[m, ch] = 0.0


@njit(cache=True, inline="always")
def _candidates(par, m, act_x, n_act, ra, rb, xa, xb, cx, cy, tw, half, cand_p, cand_s):
    """Pixels of rows ra..rb-1 (tile-local), listed in act_x[r, :n_act[r]], with x in
    [xa, xb) and 0 <= sigma <= cut: their index p = r * tw + x and sigma. Returns how
    many. cx, cy: the tile's pixel-centre coordinates (x0 + x + 0.5, y0 + r + 0.5)."""
    mx, my = par[m, _MX], par[m, _MY]
    a, b, c, cut_m = par[m, _CA], par[m, _CB], par[m, _CC], par[m, _CUT]
    nc = 0
    for r in range(ra, rb):
        dy = cy[r] - my
        # Two copies of the same sigma: a helper function for it made the whole
        # forward 3-4x slower in Numba, so the fast path repeats it.
        if n_act[r] == tw:                 # no pixel of the row has stopped: x = xa .. xb-1
            # The row's sigmas straight into the candidate buffer, in a loop without
            # branches (LLVM vectorises it), then compacted in place without branches:
            # every pixel is written at slot nc, which advances only if it passes.
            # (Slices index from 0: no wraparound tests. (b) of ``rwref bench splat``
            # -8 % on one thread.)
            n = xb - xa
            cx_row = cx[xa:xb]
            s_row = cand_s[nc:nc + n]      # nc + n <= P: each pixel is listed once
            for j in range(n):
                dx = cx_row[j] - mx
                s_row[j] = half * (a * dx * dx + c * dy * dy) + b * dx * dy
            p0 = r * tw + xa
            for j in range(n):
                sigma = s_row[j]           # read before the write: slot nc is at or before it
                k = np.uint64(nc)          # unsigned index: no wraparound test (see cand_p)
                cand_s[k] = sigma
                cand_p[k] = p0 + j
                nc += (sigma >= 0.0) & (sigma <= cut_m)
            continue
        for j in range(n_act[r]):
            x = act_x[r, j]
            if x < xa or x >= xb:
                continue
            dx = cx[x] - mx
            sigma = half * (a * dx * dx + c * dy * dy) + b * dx * dy
            if not (sigma >= 0.0) or sigma > cut_m:
                continue
            k = np.uint64(nc)
            cand_p[k] = r * tw + x
            cand_s[k] = sigma
            nc += 1
    return nc


@njit(cache=True)
def _forward_tile(t, offsets, ids, tiles_x, tile_size, width, height, means2d, conics,
                  opacities, cut, hx, hy, colors, depths, background, consts,
                  image, depth_img, T_final, last_count, n_visited, slot, pair_start,
                  pair_pixel, pair_G, entry_end, tile_rows):
    """One tile of Eq. 4-5; its composited pairs go to ``slot`` on. Returns the next free slot."""
    half, one, alpha_max, alpha_min, t_min = consts[0], consts[1], consts[2], consts[3], consts[4]
    C = colors.shape[1]
    ty = t // tiles_x
    tx = t - ty * tiles_x
    start, end = offsets[t], offsets[t + 1]
    L = end - start
    par = np.empty((L, _NPARAM), means2d.dtype)
    # The channels padded with zeros to a multiple of 8 (18 -> 24): the colour loop
    # below then runs in whole SIMD vectors, no scalar tail (the (a) forward 66 -> 55 ms
    # on one thread; the padded channels are never output, the others keep their bits).
    # Column C holds the depth, so that loop also accumulates D = sum vis * depth, with
    # the same float operations as a scalar D[p] += vis * d_m (bitwise the same; the
    # forward 2-3 % faster).
    Cp = (C + 1 + 7) // 8 * 8
    col = np.empty((L, Cp), means2d.dtype)
    # The entries' parameters are gathered GATHER_BLOCK at a time, when the loop reaches
    # them: in (a) of ``rwref bench splat`` 129k of 169k entries come after their tile
    # has stopped, and gathering all of them up front cost ~9 % of the forward.
    gathered = 0
    x0, y0 = tx * tile_size, ty * tile_size
    tw, th = min(x0 + tile_size, width) - x0, min(y0 + tile_size, height) - y0
    P = tw * th
    # Per-pixel state of the front-to-back loop (Gaussian outer, pixel inner).
    T = np.ones(P, means2d.dtype)
    S = np.zeros((P, Cp), means2d.dtype)   # colours, then the depth in column C
    last = np.zeros(P, np.int32)
    stop = np.full(P, L, np.int32)        # entries visited: L unless the pixel stopped
    done = np.zeros(P, np.bool_)
    n_done = 0
    # Per row, the x offsets of the pixels that have not stopped (compacted lazily).
    act_x = np.empty((th, tw), np.int64)
    n_act = np.full(th, tw, np.int64)
    dirty = np.zeros(th, np.bool_)
    for r in range(th):
        for x in range(tw):
            act_x[r, x] = x
    # Unsigned: an index loaded from an array is then known to be >= 0, and Numba adds
    # no negative-index wraparound to T[p], S[p], ... (the forward 6 % faster).
    cand_p = np.empty(P, np.uint32)
    cx = np.empty(tw, means2d.dtype)      # pixel centres, converted once per tile
    cy = np.empty(th, means2d.dtype)
    for x in range(tw):
        cx[x] = x0 + x + 0.5
    for r in range(th):
        cy[r] = y0 + r + 0.5
    cand_s = np.empty(P, means2d.dtype)
    cand_g = np.empty(P, means2d.dtype)
    w = slot                              # next free slot of the worker's pair arrays
    pair_start[t] = slot
    n_rows = 0
    for m in range(L):
        if n_done == P:
            for rest in range(m, L):      # stopped: the remaining entries own no pairs
                entry_end[start + rest] = w
            break
        if m == gathered:
            gathered = min(L, m + GATHER_BLOCK)
            _gather(par[m:], col[m:], ids, start + m, start + gathered, means2d, conics,
                    opacities, cut, depths, hx, hy, colors)
        entry_start = w
        xa, xb = _pixel_range(np.float64(par[m, _MX]), np.float64(par[m, _HX]), x0, x0 + tw)
        ya, yb = _pixel_range(np.float64(par[m, _MY]), np.float64(par[m, _HY]), y0, y0 + th)
        for r in range(ya - y0, yb - y0):
            if dirty[r]:
                n = 0
                for j in range(n_act[r]):
                  if not done[r * tw + act_x[r, j]]:
                      act_x[r, n] = act_x[r, j]
                      n += 1
                n_act[r] = n
                dirty[r] = False
        nc = _candidates(par, m, act_x, n_act, ya - y0, yb - y0, xa - x0, xb - x0, cx, cy,
                         tw, half, cand_p, cand_s)
        exp_neg_batch(cand_s, cand_g, nc)    # sigma <= cut < 6: no clip needed
        o_m = par[m, _OP]
        for j in range(nc):
            p = cand_p[j]
            alpha = o_m * cand_g[j]
            if alpha > alpha_max:
                alpha = alpha_max
            if not (alpha >= alpha_min):
                continue
            next_T = T[p] * (one - alpha)
            if next_T <= t_min:            # stop *before* this Gaussian
                done[p] = True
                stop[p] = m + 1
                n_done += 1
                dirty[p // tw] = True      # its row's list drops it next time
                continue
            vis = alpha * T[p]
            for ch in range(Cp):
                S[p, ch] += vis * col[m, ch]
            T[p] = next_T
            last[p] = m + 1
            pair_pixel[w] = p
            pair_G[w] = cand_g[j]
            w += 1
        if w > entry_start:              # this entry composited: it gets a gradient row
            n_rows += 1
        entry_end[start + m] = w
    for r in range(th):
        for x in range(tw):
            p = r * tw + x
            for ch in range(C):
                image[y0 + r, x0 + x, ch] = S[p, ch] + T[p] * background[ch]
            depth_img[y0 + r, x0 + x] = S[p, C]
            T_final[y0 + r, x0 + x] = T[p]
            last_count[y0 + r, x0 + x] = last[p]
            n_visited[y0 + r, x0 + x] = stop[p]
    tile_rows[t] = n_rows
    return w


@njit(cache=True)
def _forward_worker(worker, tile_order, chunks, offsets, ids, tiles_x, tile_size, width,
                    height, means2d, conics, opacities, cut, hx, hy, colors, depths, background,
                    consts, image, depth_img, T_final, last_count, n_visited, pair_start,
                    pair_pixel, pair_G, entry_end, tile_worker, tile_rows, ends):
    """One worker's share of the tiles, its pairs filling its own arrays front to back."""
    pixel_w, G_w = pair_pixel[worker], pair_G[worker]
    slot = 0
    for k in range(chunks[worker], chunks[worker + 1]):
        slot = _forward_tile(tile_order[k], offsets, ids, tiles_x, tile_size, width, height,
                             means2d, conics, opacities, cut, hx, hy, colors, depths,
                             background, consts, image, depth_img, T_final, last_count,
                             n_visited, slot, pair_start, pixel_w, G_w, entry_end, tile_rows)
    ends[worker] = slot


# Two drivers per kernel: a prange over workers (the forward: each a fixed, interleaved
# share of the tiles with its own pair arrays) or over tiles (the backward, in
# ``composite_numba_backward``), and a serial one for tiny workloads, where waking the
# thread pool costs more than the work (the forward's: one ``_forward_worker`` with all
# the tiles).
@njit(parallel=True, cache=True)
def _forward_kernel_parallel(tile_order, chunks, offsets, ids, tiles_x, tile_size,
                             width, height, means2d, conics, opacities, cut, hx, hy, colors,
                             depths, background, consts, image, depth_img, T_final, last_count,
                             n_visited, pair_start, pair_pixel, pair_G, entry_end, tile_worker,
                             tile_rows, ends):
    for worker in prange(chunks.shape[0] - 1):
        _forward_worker(worker, tile_order, chunks, offsets, ids, tiles_x, tile_size,
                        width, height, means2d, conics, opacities, cut, hx, hy, colors, depths,
                        background, consts, image, depth_img, T_final, last_count, n_visited,
                        pair_start, pair_pixel, pair_G, entry_end, tile_worker, tile_rows, ends)


PARALLEL_MIN_INTERSECTIONS = 2048   # below this, the serial driver is faster


def _use_threads(bins) -> bool:
    return (numba.get_num_threads() > 1 and bins.num_tiles > 1
            and bins.flatten_ids.shape[0] >= PARALLEL_MIN_INTERSECTIONS)


def _consts_array(dtype) -> np.ndarray:
    return np.array([0.5, 1.0, ALPHA_MAX, ALPHA_MIN, T_MIN], dtype=dtype)


def _forward_pass(means2d, conics, opacities, colors, depths, background, bins, width, height,
                  image=None, depth=None):
    """Run the forward kernel on prepared arrays: (image, depth, T_final, last_count,
    n_visited, PairList); image and depth are written into the arrays given, if any."""
    dt = means2d.dtype
    C = colors.shape[1]
    image = np.empty((height, width, C), dt) if image is None else image
    depth = np.empty((height, width), dt) if depth is None else depth
    T_final = np.empty((height, width), dt)
    last_count = np.empty((height, width), np.int32)
    n_visited = np.empty((height, width), np.int32)
    cut, hx, hy = cut_and_box_numba(conics, opacities, dt)
    threads = _use_threads(bins)
    workers = numba.get_num_threads() if threads else 1
    tile_order = _interleaved_tile_order(bins.num_tiles, workers)
    pairs, chunks = allocate_pairs(bins, means2d, hx, hy, width, height, dt, tile_order,
                                   workers)
    ends = np.empty(workers, np.int64)
    args = (tile_order, chunks, bins.tile_offsets, bins.flatten_ids, bins.tiles_x,
            bins.tile_size, int(width), int(height), means2d, conics, opacities, cut, hx, hy,
            colors, depths, background, _consts_array(dt), image, depth, T_final, last_count,
            n_visited, *pairs, ends)
    if threads:
        _forward_kernel_parallel(*args)
    else:
        _forward_worker(0, *args)
    pairs = compact_pairs(pairs, ends)
    return image, depth, T_final, last_count, n_visited, pairs


def composite_forward(means2d, conics, opacities, colors, depths, radii, width: int, height: int,
                      background, tile_size: int = TILE_SIZE, out: CompositeOutputs | None = None,
                      *, check_attributes: bool = True):
    """Eq. 4-5, parallel over tiles. Same contract as composite_numpy.composite_forward
    (``out``: write the images into these arrays; ``check_attributes``); the cache also
    holds the composited pairs (``pair_list``) for the backward."""
    arrays, bins = prepare_composite(
        means2d, conics, opacities, colors, depths, radii, width, height, background, tile_size,
        binner=bin_gaussians_numba, check_attributes=check_attributes)
    dt = arrays[0].dtype
    if out is not None:         # the kernel writes the image and depth in place
        check_out(out, width, height, arrays[3].shape[1], dt)
    into = () if out is None else (out.image, out.depth)
    image, depth, T_final, last_count, n_visited, pairs = _forward_pass(
        *arrays, bins, int(width), int(height), *into)
    if out is None:
        out = CompositeOutputs(image, depth, np.empty_like(T_final))
    np.subtract(dt.type(1.0), T_final, out=out.alpha)
    cache = CompositeCache(*arrays, bins, T_final, last_count, n_visited, int(width),
                           int(height), pairs)
    return out, cache


def composite_backward(dimage, ddepth, dalpha, cache: CompositeCache, *,
                       check_finite: bool = True) -> CompositeGrads:
    """Back to front from T_final over the recorded pairs, parallel over tiles, race-free
    (per-entry rows). A cache without pairs (from ``composite_numpy``) gets them from one
    run of the forward kernel on its inputs: the same bins give the same pairs.

    The cotangents' finiteness (``check_finite``) is checked inside the kernel, on both
    threads, as each tile reads them; only if a tile saw a non-finite value (or an
    overflow) does the exact NumPy check run, to name the first bad index. As a separate
    serial pass it cost ~0.5 ms per camera of ``rwref bench splat`` (b).
    """
    originals = (dimage, ddepth, dalpha)
    dimage, ddepth, dalpha = check_composite_cotangents(dimage, ddepth, dalpha, cache, False)
    bins, dt = cache.bins, cache.means2d.dtype
    pairs = cache.pairs
    if pairs is None:
        pairs = _forward_pass(cache.means2d, cache.conics, cache.opacities, cache.colors,
                              cache.depths, cache.background, bins, cache.width,
                              cache.height)[-1]
    N, C = cache.colors.shape
    row_start = np.concatenate([[0], np.cumsum(pairs.tile_rows)]).astype(np.int64)
    rows = np.empty((row_start[-1], 7 + C), dt)        # every row is written once,
    row_ids = np.empty(row_start[-1], np.int64)        # with the Gaussian it belongs to
    tile_bad = np.zeros(bins.num_tiles, np.bool_)     # set by a tile with a non-finite value
    kernel = backward_kernel_parallel if _use_threads(bins) else backward_kernel_serial
    kernel(_interleaved_tile_order(bins.num_tiles), bins.tile_offsets, bins.flatten_ids,
           bins.tiles_x, bins.tile_size, cache.width, cache.height, cache.means2d, cache.conics,
           cache.opacities, cache.colors, cache.depths, cache.background, _consts_array(dt),
           cache.T_final, cache.last_count, *pairs, dimage, ddepth, dalpha, row_start, rows,
           row_ids, tile_bad)
    if check_finite and tile_bad.any():
        check_composite_cotangents(*originals, cache, True)    # raises, naming the index
    return reduce_rows(row_ids, rows, N)
