"""Alpha compositing, Eq. 4-5: the parallel Numba kernel.

Same contract as :mod:`rwref.splat.composite` (the reference a reader studies; its
docstring has the maths and the non-differentiable points): the same signature, a
cache with the fields of ``CompositeCache`` (a cache from either backend feeds either
backward) and the same numbers up to the order of floating-point sums (the discrete
decisions agree exactly, see ``exp_neg``). Only the fast path has: ``out=`` (write the
images into given arrays, render()'s slices), ``check_attributes=False`` (render() has
checked opacities and colors once for the scene) and the composited pairs in its
:class:`CompositeNumbaCache`.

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
* The kernels take their arrays in a few named tuples (:class:`Splats`,
  :class:`PixelBoxes`, :class:`Images`, :class:`Workers`, ``tiles_numba.TileLists``,
  ``pair_list.PairList``; the backward's ``Cotangents`` and ``GradientRows``), unpacked
  once at the top of a function: unpacked inside a hot loop they cost reference
  counting there. Each kernel has one body (a worker's tiles; one tile) that a
  ``prange`` driver runs on all threads and a serial call runs on this one.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from numba import njit, prange

from ...core.checks import check_array, check_shape
from ..composite import (ALPHA_MAX, ALPHA_MIN, T_MIN, CompositeGrads, CompositeOutputs,
                         binned_radii, check_composite_cotangents, check_composite_inputs,
                         working_arrays)
from ..tiles import TILE_SIZE, TileBins
from .composite_numba_backward import (Cotangents, GradientRows, backward_kernel_parallel,
                                       backward_kernel_serial)
from .entry_rows import reduce_rows
from .exp_neg_numba import exp_neg_batch
from .pair_list import PairList, allocate_pairs, compact_pairs
from .pixel_box import cut_and_box_numba
from .pixel_box import pixel_range as _pixel_range
from .tiles_numba import bin_gaussians_numba, tile_lists

__all__ = ["CompositeNumbaCache", "Splats", "PixelBoxes", "Images", "Workers", "check_out",
           "composite_forward", "composite_backward"]

# Columns of the gathered per-entry parameters.
_MX, _MY, _CA, _CB, _CC, _OP, _CUT, _HX, _HY = range(9)
_NPARAM = 9
GATHER_BLOCK = 32   # tile-list entries gathered at a time by the forward


class CompositeNumbaCache(NamedTuple):
    """The cache of this forward: the fields of ``CompositeCache`` in its order (so that
    ``composite.composite_backward`` reads it too), then the composited pairs."""
    means2d: np.ndarray
    conics: np.ndarray
    opacities: np.ndarray
    colors: np.ndarray
    depths: np.ndarray
    background: np.ndarray
    bins: TileBins
    T_final: np.ndarray
    last_count: np.ndarray
    n_visited: np.ndarray
    width: int
    height: int
    pairs: PairList       # what the forward composited, for the backward (``pair_list``)


class Splats(NamedTuple):
    """The compositor's inputs in the working dtype, as the kernels read them."""
    means2d: np.ndarray     # (N, 2)
    conics: np.ndarray      # (N, 3)
    opacities: np.ndarray   # (N,)
    colors: np.ndarray      # (N, C)
    depths: np.ndarray      # (N,)
    background: np.ndarray  # (C,)
    consts: np.ndarray      # (5,) 0.5, 1, ALPHA_MAX, ALPHA_MIN, T_MIN in the working dtype


class PixelBoxes(NamedTuple):
    """Per Gaussian, the sigma cut and the pixel box's half-sizes (``pixel_box``)."""
    cut: np.ndarray   # (N,)
    hx: np.ndarray    # (N,)
    hy: np.ndarray    # (N,)


class Images(NamedTuple):
    """What the forward kernel writes per pixel."""
    image: np.ndarray       # (H, W, C)
    depth: np.ndarray       # (H, W)
    T_final: np.ndarray     # (H, W)
    last_count: np.ndarray  # (H, W) int32
    n_visited: np.ndarray   # (H, W) int32


class Workers(NamedTuple):
    """The forward's shares: worker w composites tiles tile_order[chunks[w]:chunks[w + 1]]
    into its own pair arrays and writes how many pairs it stored to ends[w]."""
    tile_order: np.ndarray  # (tiles,) int64, interleaved (_interleaved_tile_order)
    chunks: np.ndarray      # (workers + 1,) int64
    ends: np.ndarray        # (workers,) int64


def _interleaved_tile_order(num_tiles: int, k: int | None = None) -> np.ndarray:
    """Tiles 0, k, 2k, ..., 1, k+1, ... so each thread's chunk samples the whole image
    (k = the number of threads unless given)."""
    k = max(1, numba.get_num_threads() if k is None else k)
    return np.concatenate([np.arange(w, num_tiles, k) for w in range(k)]).astype(np.int64)


@njit(cache=True, inline="always")
def _gather(par, col, ids, start, end, means2d, conics, opacities, cut, depths, hx, hy, colors):
    """Entries start..end-1 of the tile list into rows 0.. of par and col (the colours,
    then the depth, then zeros up to col's padded width). It takes the arrays one by one,
    unpacked once per tile: unpacking the named tuples here, inside the tile's entry
    loop, made the forward ~9 % slower (reference counting in the loop)."""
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
def _forward_tile(t, slot, pair_pixel, pair_G, tiles, splats, boxes, images, pairs):
    """One tile of Eq. 4-5; its composited pairs go to the worker's ``pair_pixel`` and
    ``pair_G`` from ``slot`` on. Returns the next free slot."""
    offsets, ids, tiles_x, tile_size, width, height = tiles
    means2d, conics, opacities, colors, depths, background, consts = splats
    cut, hx, hy = boxes
    image, depth_img, T_final, last_count, n_visited = images
    pair_start, entry_end, tile_rows = pairs.pair_start, pairs.entry_end, pairs.tile_rows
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
def _forward_worker(worker, workers, tiles, splats, boxes, images, pairs):
    """One worker's share of the tiles, its pairs filling its own arrays front to back.
    Called directly, worker 0 of one does all the tiles: the serial driver for tiny
    workloads, where waking the thread pool costs more than the work."""
    tile_order, chunks, ends = workers
    pixel_w, G_w = pairs.pixel[worker], pairs.G[worker]
    slot = 0
    for k in range(chunks[worker], chunks[worker + 1]):
        slot = _forward_tile(tile_order[k], slot, pixel_w, G_w, tiles, splats, boxes, images,
                             pairs)
    ends[worker] = slot


@njit(parallel=True, cache=True)
def _forward_parallel(workers, tiles, splats, boxes, images, pairs):
    """The parallel driver: each worker a fixed, interleaved share of the tiles, with its
    own pair arrays (no two threads write one place)."""
    # Numba cannot pass a tuple inside a named tuple (PairList.pixel, .G) into a prange
    # body: the fields go in one by one and the PairList is rebuilt inside.
    pair_start, pixel, G, entry_end, tile_worker, tile_rows = pairs
    for worker in prange(workers.chunks.shape[0] - 1):
        _forward_worker(worker, workers, tiles, splats, boxes, images,
                        PairList(pair_start, pixel, G, entry_end, tile_worker, tile_rows))


PARALLEL_MIN_INTERSECTIONS = 2048   # below this, one worker on this thread is faster


def _use_threads(bins) -> bool:
    return (numba.get_num_threads() > 1 and bins.num_tiles > 1
            and bins.flatten_ids.shape[0] >= PARALLEL_MIN_INTERSECTIONS)


def _consts_array(dtype) -> np.ndarray:
    return np.array([0.5, 1.0, ALPHA_MAX, ALPHA_MIN, T_MIN], dtype=dtype)


def _splats(means2d, conics, opacities, colors, depths, background) -> Splats:
    return Splats(means2d, conics, opacities, colors, depths, background,
                  _consts_array(means2d.dtype))


def _forward_pass(splats: Splats, bins, width, height, image=None, depth=None):
    """Run the forward kernel on prepared arrays: (Images, PairList); image and depth
    are written into the arrays given, if any."""
    dt = splats.means2d.dtype
    C = splats.colors.shape[1]
    images = Images(np.empty((height, width, C), dt) if image is None else image,
                    np.empty((height, width), dt) if depth is None else depth,
                    np.empty((height, width), dt), np.empty((height, width), np.int32),
                    np.empty((height, width), np.int32))
    boxes = PixelBoxes(*cut_and_box_numba(splats.conics, splats.opacities, dt))
    threads = _use_threads(bins)
    n_workers = numba.get_num_threads() if threads else 1
    tile_order = _interleaved_tile_order(bins.num_tiles, n_workers)
    pairs, chunks = allocate_pairs(bins, splats.means2d, boxes.hx, boxes.hy, width, height, dt,
                                   tile_order, n_workers)
    workers = Workers(tile_order, chunks, np.empty(n_workers, np.int64))
    args = (workers, tile_lists(bins, width, height), splats, boxes, images, pairs)
    if threads:
        _forward_parallel(*args)
    else:
        _forward_worker(0, *args)
    return images, compact_pairs(pairs, workers.ends)


def _check_shapes(means2d, conics, opacities, colors, depths, radii, background) -> None:
    """``composite.check_composite_inputs`` without the value checks of opacities and
    colors, which render() has made once for the whole scene."""
    dims = check_array("means2d", means2d, ("N", 2))
    check_array("conics", conics, ("N", 3), dims)
    check_array("opacities", opacities, ("N",), dims, finite=False)
    check_array("colors", colors, ("N", "C"), dims, finite=False)
    check_array("depths", depths, ("N",), dims)
    check_shape("radii", radii, ("N", 2), dims)
    if radii.dtype.kind not in "iu":
        raise TypeError(f"radii: expected an integer array, got {radii.dtype}")
    check_array("background", np.asarray(background), ("C",), dims)


def check_out(out, width: int, height: int, channels: int, dtype):
    """Validate the ``out=`` buffers of composite_forward: a CompositeOutputs of
    C-contiguous arrays, image (H, W, C), depth and alpha (H, W), in the forward's dtype."""
    if not isinstance(out, CompositeOutputs):
        raise TypeError(f"out: expected CompositeOutputs, got {type(out).__name__}")
    for name, arr, shape in (("image", out.image, (height, width, channels)),
                             ("depth", out.depth, (height, width)),
                             ("alpha", out.alpha, (height, width))):
        if not isinstance(arr, np.ndarray) or arr.shape != shape or arr.dtype != dtype:
            got = (arr.shape, arr.dtype) if isinstance(arr, np.ndarray) else type(arr).__name__
            raise ValueError(f"out.{name}: expected a {np.dtype(dtype)} array of shape {shape}, "
                             f"got {got}")
        if not arr.flags.c_contiguous or not arr.flags.writeable:
            raise ValueError(f"out.{name}: expected a writeable C-contiguous array")
    return out


def composite_forward(means2d, conics, opacities, colors, depths, radii, width: int, height: int,
                      background, tile_size: int = TILE_SIZE, out: CompositeOutputs | None = None,
                      *, check_attributes: bool = True):
    """Eq. 4-5, parallel over tiles: ``composite.composite_forward``'s contract, binned by
    ``tiles_numba``. Returns ``(CompositeOutputs, CompositeNumbaCache)``.

    ``out``: write the images into these arrays (``check_out``) and return them: render()
    passes camera v's slices of its (V, H, W, ...) outputs. ``check_attributes=False``:
    the caller has checked the values of opacities and colors (only their shapes are
    checked here); means2d, conics and depths are always checked in full.
    """
    check = check_composite_inputs if check_attributes else _check_shapes
    check(means2d, conics, opacities, colors, depths, radii, background)
    arrays = working_arrays(means2d, conics, opacities, colors, depths, background)
    bins = bin_gaussians_numba(arrays[0], binned_radii(arrays[2], radii), arrays[4], width,
                               height, tile_size)
    dt = arrays[0].dtype
    if out is not None:         # the kernel writes the image and depth in place
        check_out(out, width, height, arrays[3].shape[1], dt)
    into = () if out is None else (out.image, out.depth)
    images, pairs = _forward_pass(_splats(*arrays), bins, int(width), int(height), *into)
    if out is None:
        out = CompositeOutputs(images.image, images.depth, np.empty_like(images.T_final))
    np.subtract(dt.type(1.0), images.T_final, out=out.alpha)
    cache = CompositeNumbaCache(*arrays, bins, images.T_final, images.last_count,
                                images.n_visited, int(width), int(height), pairs)
    return out, cache


def composite_backward(dimage, ddepth, dalpha, cache, *,
                       check_finite: bool = True) -> CompositeGrads:
    """Back to front from T_final over the recorded pairs, parallel over tiles, race-free
    (per-entry rows). ``cache``: a CompositeNumbaCache, or a ``CompositeCache`` of the
    reference, which has no pairs: they come from one run of the forward kernel on its
    inputs (the same bins give the same pairs).

    The cotangents' finiteness (``check_finite``) is checked inside the kernel, on both
    threads, as each tile reads them; only if a tile saw a non-finite value (or an
    overflow) does the exact NumPy check run, to name the first bad index. As a separate
    serial pass it cost ~0.5 ms per camera of ``rwref bench splat`` (b).
    """
    originals = (dimage, ddepth, dalpha)
    cots = Cotangents(*check_composite_cotangents(dimage, ddepth, dalpha, cache, False))
    bins = cache.bins
    splats = _splats(cache.means2d, cache.conics, cache.opacities, cache.colors, cache.depths,
                     cache.background)
    if isinstance(cache, CompositeNumbaCache):
        pairs = cache.pairs
    else:
        pairs = _forward_pass(splats, bins, cache.width, cache.height)[1]
    N, C = cache.colors.shape
    row_start = np.concatenate([[0], np.cumsum(pairs.tile_rows)]).astype(np.int64)
    grads = GradientRows(row_start,
                         np.empty((row_start[-1], 7 + C), splats.means2d.dtype),  # each row
                         np.empty(row_start[-1], np.int64),     # written once, with its Gaussian
                         np.zeros(bins.num_tiles, np.bool_))    # set by a tile with a bad value
    kernel = backward_kernel_parallel if _use_threads(bins) else backward_kernel_serial
    kernel(_interleaved_tile_order(bins.num_tiles), tile_lists(bins, cache.width, cache.height),
           splats, cache.T_final, cache.last_count, pairs, cots, grads)
    if check_finite and grads.tile_bad.any():
        check_composite_cotangents(*originals, cache, True)    # raises, naming the index
    return reduce_rows(grads.row_ids, grads.rows, N)
