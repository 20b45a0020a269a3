"""Alpha compositing, Eq. 4-5: the Numba backward kernel of ``composite_numba``.

``composite_numba.composite_backward`` prepares its arrays and calls one of the two
drivers of the one per-tile body here: ``backward_kernel_parallel`` (a ``prange`` over
the tiles in the interleaved order) or ``backward_kernel_serial`` (a ``range``, for tiny
workloads, where waking the thread pool costs more than the work). Per tile, back to
front from T_final over the pairs the forward recorded (``pair_list``): T is recovered
as T_i = T_{i+1} / (1 - alpha_i), B (the loss behind) accumulates, and each entry with
pairs writes its own gradient row (``entry_rows``), so no two threads write one place.
The maths and the non-differentiable points are in ``composite``'s docstring.

While each tile reads the cotangents it also checks them: ``tile_bad[t]`` is set if a
value is not finite (or so large that the probe overflows); composite_backward then
runs the exact check, which names the index.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .pair_list import PairList

__all__ = ["Cotangents", "GradientRows", "backward_kernel_parallel", "backward_kernel_serial"]


class Cotangents(NamedTuple):
    """The cotangents of the forward's outputs, in its dtype, C-contiguous."""
    dimage: np.ndarray   # (H, W, C)
    ddepth: np.ndarray   # (H, W)
    dalpha: np.ndarray   # (H, W)


class GradientRows(NamedTuple):
    """What the kernel writes: one gradient row per composited tile-list entry (``entry_rows``)."""
    row_start: np.ndarray   # (tiles + 1,) int64: tile t's rows are row_start[t] .. [t + 1]
    rows: np.ndarray        # (R, 7 + C): dmean_x, dmean_y, da, db, dc, dopacity, ddepth, dcolors
    row_ids: np.ndarray     # (R,) int64: the Gaussian of each row
    tile_bad: np.ndarray    # (tiles,) bool: the tile read a non-finite cotangent


@njit(cache=True, fastmath={"reassoc"})
def _dot(x, y):
    """x . y. ``reassoc`` lets the compiler split the sum into SIMD lanes instead of one
    serial chain of C dependent adds (the backward's hot spot at C = 18 channels); the
    rounding differs from the reference's sequential sum only in the last bits."""
    acc = x.dtype.type(0.0)
    for ch in range(x.shape[0]):
        acc += x[ch] * y[ch]
    return acc


@njit(cache=True)
def _backward_tile(t, tiles, splats, T_final, last_count, pairs, cots, grads):
    """Tile t back to front. ``tiles``: tiles_numba.TileLists; ``splats``:
    composite_numba.Splats; ``pairs``: pair_list.PairList."""
    offsets, ids, tiles_x, tile_size, width, height = tiles
    means2d, conics, opacities, colors, depths, background, consts = splats
    pair_start, pair_pixel, pair_G, entry_end, tile_worker, tile_rows = pairs
    dimage, ddepth, dalpha = cots
    row_start, rows, row_ids, tile_bad = grads
    half, one, alpha_max = consts[0], consts[1], consts[2]
    dt = means2d.dtype.type
    C = colors.shape[1]
    ty = t // tiles_x
    tx = t - ty * tiles_x
    start = offsets[t]
    x0, y0 = tx * tile_size, ty * tile_size
    tw, th = min(x0 + tile_size, width) - x0, min(y0 + tile_size, height) - y0
    P = tw * th
    # Per-pixel state of the back-to-front loop: T (recovered), B (loss behind).
    T = np.empty(P, means2d.dtype)
    B = np.empty(P, means2d.dtype)
    cx_of = np.empty(P, means2d.dtype)     # pixel index -> its centre (x + 0.5, y + 0.5)
    cy_of = np.empty(P, means2d.dtype)
    # The tile's dS and dD, channels padded with zeros to a multiple of 8 as in the
    # forward (whole SIMD vectors in the two colour loops below).
    Cp = (C + 7) // 8 * 8
    dS = np.zeros((P, Cp), means2d.dtype)
    dD_px = np.empty(P, means2d.dtype)
    n_max = 0
    # The finiteness check of the cotangents, free here since every value is read once:
    # probe = sum of 0 * (dot_bg + ddepth + dalpha) over the tile's pixels is 0 if they are
    # all finite and nan if one is not (inf * 0 = nan; any bad dimage value makes dot_bg
    # inf or nan, whatever the background). A finite value large enough to overflow
    # dot_bg raises the flag too; composite_backward then runs the exact check.
    probe = dt(0.0)
    for r in range(th):
        for x in range(tw):
            p = r * tw + x
            cx_of[p], cy_of[p] = dt(x0 + x + 0.5), dt(y0 + r + 0.5)
            T[p] = T_final[y0 + r, x0 + x]
            n_max = max(n_max, last_count[y0 + r, x0 + x])
            dot_bg = dt(0.0)
            for ch in range(C):
                dS[p, ch] = dimage[y0 + r, x0 + x, ch]
                dot_bg = dot_bg + dimage[y0 + r, x0 + x, ch] * background[ch]
            dD_px[p] = ddepth[y0 + r, x0 + x]
            B[p] = (dot_bg - dalpha[y0 + r, x0 + x]) * T[p]
            probe += (dot_bg + dD_px[p] + dalpha[y0 + r, x0 + x]) * dt(0.0)
    tile_bad[t] = not (probe == 0.0)
    pixel_w, G_w = pair_pixel[tile_worker[t]], pair_G[tile_worker[t]]   # this tile's pairs
    row = row_start[t] + tile_rows[t]        # one past this tile's last gradient row
    gcol = np.empty(Cp, means2d.dtype)
    col = np.zeros(Cp, means2d.dtype)
    for m in range(n_max - 1, -1, -1):
        e = start + m                                # this tile's own row: no race
        k0 = pair_start[t] if m == 0 else entry_end[e - 1]
        k1 = entry_end[e]
        if k0 == k1:                                 # composited nowhere: no row, no gradient
            continue
        g = ids[e]
        mx, my = means2d[g, 0], means2d[g, 1]
        a, b, c = conics[g, 0], conics[g, 1], conics[g, 2]
        o_m, d_m = opacities[g], depths[g]
        g_mx = g_my = g_a = g_b = g_c = g_o = g_d = dt(0.0)
        for ch in range(C):
            col[ch] = colors[g, ch]
        for ch in range(Cp):
            gcol[ch] = 0.0
        for k in range(k0, k1):                      # the pixels entry m was composited into
            p = np.int64(pixel_w[k])
            G = G_w[k]
            raw = o_m * G
            alpha = raw
            if alpha > alpha_max:
                alpha = alpha_max
            dx = cx_of[p] - mx
            dy = cy_of[p] - my
            one_minus = one - alpha
            T_before = T[p] / one_minus          # T_i from T_{i+1}
            vis = alpha * T_before
            dD = dD_px[p]
            gval = dD * d_m + _dot(dS[p], col)   # g_i = dS . s_i + dD d_i
            dal = gval * T_before - B[p] / one_minus
            B[p] = B[p] + gval * vis
            T[p] = T_before
            g_d += dD * vis
            for ch in range(Cp):
                gcol[ch] += dS[p, ch] * vis
            if raw <= alpha_max:                 # the clamp kills the gradient
                g_o += dal * G
                dsig = -dal * raw
                g_a += dsig * half * dx * dx
                g_b += dsig * dx * dy
                g_c += dsig * half * dy * dy
                g_mx += -dsig * (a * dx + b * dy)
                g_my += -dsig * (b * dx + c * dy)
        row -= 1                                     # the tile's rows, filled from the end
        row_ids[row] = g
        rows[row, 0] = g_mx
        rows[row, 1] = g_my
        rows[row, 2] = g_a
        rows[row, 3] = g_b
        rows[row, 4] = g_c
        rows[row, 5] = g_o
        rows[row, 6] = g_d
        for ch in range(C):
            rows[row, 7 + ch] = gcol[ch]


@njit(parallel=True, cache=True)
def backward_kernel_parallel(tile_order, tiles, splats, T_final, last_count, pairs, cots, grads):
    # Numba cannot pass a tuple inside a named tuple (PairList.pixel, .G) into a prange
    # body: the fields go in one by one and the PairList is rebuilt inside.
    pair_start, pixel, G, entry_end, tile_worker, tile_rows = pairs
    for k in prange(tile_order.shape[0]):
        _backward_tile(tile_order[k], tiles, splats, T_final, last_count,
                       PairList(pair_start, pixel, G, entry_end, tile_worker, tile_rows), cots,
                       grads)


@njit(cache=True)
def backward_kernel_serial(tile_order, tiles, splats, T_final, last_count, pairs, cots, grads):
    for k in range(tile_order.shape[0]):
        _backward_tile(tile_order[k], tiles, splats, T_final, last_count, pairs, cots, grads)
