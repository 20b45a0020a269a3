"""The backward's per-entry gradient rows, added into per-Gaussian gradients (Eq. 4-5).

The Numba backward of ``composite_numba`` is parallel over tiles. Two tiles can hold
the same Gaussian, so two threads adding into one Gaussian's gradient would race.
Instead, each tile-list entry (one Gaussian in one tile) writes its own row of

    rows (R, 7 + C) = [dmean_x, dmean_y, da, db, dc, dopacity, ddepth, dcolor_0..C-1]

Only the entries with at least one composited pair get a row (about 43 % of the
entries in ``rwref bench splat`` (b): the rest lie behind pixels that had already
stopped, or miss every pixel's 1/255 test). The forward counts them per tile
(``PairList.tile_rows``); tile t's rows are ``row_start[t] .. row_start[t + 1]``
(prefix sums of the counts), in entry order, and the backward writes each row with
its Gaussian's index (``row_ids``). ``composited_entries`` is the NumPy reference of
that numbering. This module then sums the rows of each Gaussian straight into the
five gradient arrays:

    d[g] = sum over the rows r with row_ids[r] = g, in increasing r, of rows[r]

The sum runs serially in entry order (tile order), so the gradients do not depend on
the number of threads; the NumPy reference (``composite``) accumulates in the
same tile order, and the parity tests compare the two.

Why serial: the pass streams the whole rows array once and is bound by memory, not
arithmetic. Split over two threads by Gaussian (each thread owning blocks of 64
indices, so the order per Gaussian is kept) it was slower, not faster: 0.61 against
0.50 ms for 52k rows of 25 floats (docs/performance.md). What it replaced
cost more than the sum itself: one (N, 7 + C) array, then five strided column copies
out of it (12 ms of the 93 ms two-thread backward of ``rwref bench splat`` (b)).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..composite import CompositeGrads

__all__ = ["composited_entries", "reduce_rows", "reduce_rows_numpy"]


def composited_entries(offsets, ids, pairs):
    """The NumPy reference of the rows' numbering: which tile-list entries own composited
    pairs, in entry order.

    Entry e of tile t owns the pairs ``entry_end[e - 1] .. entry_end[e]`` (from
    ``pair_start[t]`` for the tile's first entry; ``pair_list``). Returns ``row_of_entry``
    (M,) int64, the row of each such entry (-1 for the others), and ``row_ids`` (rows,)
    int64, the Gaussian of each row.
    """
    M = ids.shape[0]
    n_tiles = offsets.shape[0] - 1
    if pairs.entry_end.shape != (M,) or pairs.pair_start.shape != (n_tiles,):
        raise ValueError(f"pairs: entry_end {pairs.entry_end.shape} and pair_start "
                         f"{pairs.pair_start.shape} do not match {M} entries in "
                         f"{n_tiles} tiles")
    entry_start = np.empty(M, np.int64)
    entry_start[1:] = pairs.entry_end[:-1]
    first = np.flatnonzero(np.diff(offsets) > 0)          # tiles with entries
    entry_start[offsets[first]] = pairs.pair_start[first]
    live = pairs.entry_end > entry_start
    row_of_entry = np.where(live, np.cumsum(live) - 1, -1)
    return row_of_entry, ids[live]


@njit(cache=True)
def _reduce_rows_kernel(ids, rows, dmeans2d, dconics, dopacities, ddepths, dcolors):
    for m in range(ids.shape[0]):
        g = ids[m]
        dmeans2d[g, 0] += rows[m, 0]
        dmeans2d[g, 1] += rows[m, 1]
        dconics[g, 0] += rows[m, 2]
        dconics[g, 1] += rows[m, 3]
        dconics[g, 2] += rows[m, 4]
        dopacities[g] += rows[m, 5]
        ddepths[g] += rows[m, 6]
        for ch in range(dcolors.shape[1]):
            dcolors[g, ch] += rows[m, 7 + ch]


def reduce_rows(ids, rows, n_gaussians: int) -> CompositeGrads:
    """Per-Gaussian gradients from the gradient rows: ids (R,) int64, the Gaussian of each
    row (each in [0, n_gaussians)); rows (R, 7 + C)."""
    if rows.ndim != 2 or rows.shape[1] < 7:
        raise ValueError(f"rows: expected shape (M, 7 + C), got {rows.shape}")
    M, width = rows.shape
    if ids.shape != (M,):
        raise ValueError(f"ids: expected shape ({M},), got {ids.shape}")
    if M and (ids.min() < 0 or ids.max() >= n_gaussians):
        raise ValueError(f"ids: values must lie in [0, {n_gaussians}), got "
                         f"[{ids.min()}, {ids.max()}]")
    dt, N = rows.dtype, n_gaussians
    grads = CompositeGrads(np.zeros((N, 2), dt), np.zeros((N, 3), dt), np.zeros(N, dt),
                           np.zeros((N, width - 7), dt), np.zeros(N, dt))
    _reduce_rows_kernel(ids, rows, grads.dmeans2d, grads.dconics, grads.dopacities,
                        grads.ddepths, grads.dcolors)
    return grads


def reduce_rows_numpy(ids, rows, n_gaussians: int) -> CompositeGrads:
    """The NumPy twin: ``np.add.at`` adds repeated indices in order, one after another."""
    out = np.zeros((n_gaussians, rows.shape[1]), rows.dtype)
    np.add.at(out, ids, rows)
    return CompositeGrads(out[:, 0:2].copy(), out[:, 2:5].copy(), out[:, 5].copy(),
                          out[:, 7:].copy(), out[:, 6].copy())
