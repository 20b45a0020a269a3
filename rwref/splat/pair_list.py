"""The composited pairs the Numba forward records for its backward (Eq. 4-5).

The backward of alpha compositing needs, for every pixel, the Gaussians that
were composited into it, and each one's G = exp(-sigma). The forward has just
found exactly those (the pixel box, the sigma cut, the 1/255 skip, the early
stop) and computed every G. Finding them again in the backward was about half
of its time (docs/performance.md, session 6), so the forward writes them down:

    pair k = (p_k, G_k)     p_k: pixel index inside its tile, row-major (r * tw + x)
                            G_k: exp(-sigma) of that pixel and that tile-list entry

The pairs of tile t are stored from ``pair_start[t]`` on, grouped by tile-list
entry in front-to-back order: entry e = (tile t, position m) owns the pairs
``entry_end[e - 1] .. entry_end[e]`` (from ``pair_start[t]`` for m = 0). The
backward walks the entries of a tile back to front and, within an entry, its
pairs; it never evaluates a pixel that was not composited.

The parallel forward has one worker per thread, each with a fixed share of the
tiles and its own region of the list, which it fills densely, tile after tile:
no two workers write the same slot. A region is sized by an upper bound known
before compositing: the pixels of each entry's box inside its tile
(``pixel_box``), summed over the worker's tiles. Why regions per worker and
not a slice per tile: the bound is loose (2-6x on the bench's scenes, since
most pixels stop early or fall outside the ellipse), and ``np.empty`` memory
is only made resident where it is written; one dense prefix per worker touches
no page that holds no pair, while a slice per tile would touch a page (or a 2 MB
huge page) per tile. Which worker stored a tile's pairs changes no result.
After the forward, ``compact_pairs`` moves the regions together and gives the
unused tail back (``ndarray.resize``, a realloc that shrinks in place), so a
cache holds only the pairs it has: 5 bytes per pair in float32 with 16 x 16 tiles
(``pixel_index_dtype``).

Changing nothing in the results: the backward computes the same floating-point
operations on the same G values as the one that recomputed them.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .pixel_box import pixel_range

__all__ = ["PairList", "allocate_pairs", "compact_pairs", "pixel_index_dtype",
           "MAX_TILE_PIXELS"]

MAX_TILE_PIXELS = 1 << 16      # pixel indices inside a tile are stored in at most 16 bits


def pixel_index_dtype(tile_size: int):
    """The smallest unsigned type for a pixel index inside a tile: uint8 for the 16 x 16
    tiles of DESIGN.md (256 pixels; one byte less per pair to write and read, which
    made the forward 2-3 % faster in session 7), uint16 up to 256 x 256."""
    P = int(tile_size) * int(tile_size)
    if P > MAX_TILE_PIXELS:
        raise ValueError(f"tile_size {tile_size}: a tile must have at most "
                         f"{MAX_TILE_PIXELS} pixels (pixel indices are at most uint16)")
    return np.uint8 if P <= 256 else np.uint16


class PairList(NamedTuple):
    pair_start: np.ndarray   # (tiles,) int64: first slot of each tile's pairs
    pixel: np.ndarray        # (pairs,) uint8 or uint16: pixel index inside the tile
    G: np.ndarray            # (pairs,) float: exp(-sigma) of the pair
    entry_end: np.ndarray    # (M,) int64: one past the last pair of each tile-list entry


@njit(parallel=True, cache=True)
def _capacity_kernel(offsets, ids, tiles_x, tile_size, width, height, means2d, hx, hy, cap):
    for t in prange(offsets.shape[0] - 1):
        ty = t // tiles_x
        tx = t - ty * tiles_x
        x0, y0 = tx * tile_size, ty * tile_size
        x1, y1 = min(x0 + tile_size, width), min(y0 + tile_size, height)
        total = 0
        for e in range(offsets[t], offsets[t + 1]):
            g = ids[e]
            xa, xb = pixel_range(np.float64(means2d[g, 0]), np.float64(hx[g]), x0, x1)
            ya, yb = pixel_range(np.float64(means2d[g, 1]), np.float64(hy[g]), y0, y1)
            total += max(xb - xa, 0) * max(yb - ya, 0)
        cap[t] = total


def allocate_pairs(bins, means2d, hx, hy, width: int, height: int, dtype, tile_order,
                   workers: int):
    """An empty PairList with room for every pair the forward can composite, and the
    workers' shares: ``chunks`` (workers + 1,) into ``tile_order`` (worker w composites
    tiles tile_order[chunks[w]:chunks[w + 1]]) and ``regions`` (workers,), the first slot of
    each worker's region of the list."""
    index_dtype = pixel_index_dtype(bins.tile_size)
    cap = np.empty(bins.num_tiles, np.int64)
    _capacity_kernel(bins.tile_offsets, bins.flatten_ids, bins.tiles_x, bins.tile_size,
                     int(width), int(height), means2d, hx, hy, cap)
    n_tiles = bins.num_tiles
    # Worker w gets the w-th interleaved group of tile_order (tiles w, w + k, w + 2k, ...;
    # composite_numba._interleaved_tile_order), so each worker samples the whole image.
    sizes = [len(range(w, n_tiles, workers)) for w in range(workers)]
    chunks = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    per_worker = np.array([cap[tile_order[chunks[w]:chunks[w + 1]]].sum()
                           for w in range(workers)], np.int64)
    regions = np.concatenate([[0], np.cumsum(per_worker)[:-1]]).astype(np.int64)
    n = int(per_worker.sum())
    pairs = PairList(np.zeros(n_tiles, np.int64), np.empty(n, index_dtype), np.empty(n, dtype),
                     np.empty(bins.flatten_ids.shape[0], np.int64))
    return pairs, chunks, regions


def compact_pairs(pairs: PairList, bins, tile_order, chunks, regions, ends) -> PairList:
    """Close the gaps between the workers' regions (``ends[w]``: one past worker w's last
    pair) and shrink the arrays to the pairs written; the slots of the tiles and entries
    move with their pairs."""
    pixel, G = pairs.pixel, pairs.G
    shift = np.zeros(bins.num_tiles, np.int64)      # how far each tile's pairs move down
    pos = 0
    for w in range(regions.shape[0]):
        a, b = int(regions[w]), int(ends[w])
        if a != pos:                                # numpy copes with the overlap
            pixel[pos:pos + b - a] = pixel[a:b]
            G[pos:pos + b - a] = G[a:b]
            shift[tile_order[chunks[w]:chunks[w + 1]]] = a - pos
        pos += b - a
    pixel.resize(pos, refcheck=False)               # in place: no copy of what is kept
    G.resize(pos, refcheck=False)
    entry_shift = np.repeat(shift, np.diff(bins.tile_offsets))
    return PairList(pairs.pair_start - shift, pixel, G, pairs.entry_end - entry_shift)
