"""The composited pairs the Numba forward records for its backward (Eq. 4-5).

The backward of alpha compositing needs, for every pixel, the Gaussians that
were composited into it, and each one's G = exp(-sigma). The forward has just
found exactly those (the pixel box, the sigma cut, the 1/255 skip, the early
stop) and computed every G. Finding them again in the backward was about half
of its time (docs/performance.md), so the forward writes them down:

    pair k = (p_k, G_k)     p_k: pixel index inside its tile, row-major (r * tw + x)
                            G_k: exp(-sigma) of that pixel and that tile-list entry

The pairs of tile t are stored from ``pair_start[t]`` on, grouped by tile-list
entry in front-to-back order: entry e = (tile t, position m) owns the pairs
``entry_end[e - 1] .. entry_end[e]`` (from ``pair_start[t]`` for m = 0). The
backward walks the entries of a tile back to front and, within an entry, its
pairs; it never evaluates a pixel that was not composited.

The parallel forward has one worker per thread, each with a fixed share of the
tiles and its own pair arrays (``pixel[w]``, ``G[w]``; ``tile_worker[t]`` says whose
arrays hold tile t, and ``pair_start`` and ``entry_end`` are slots in them), which it
fills densely, tile after tile: no two workers write the same array. Each is sized by
an upper bound known before compositing: the pixels of each entry's box inside its
tile (``pixel_box``), summed over the worker's tiles. Why arrays per worker and not
a slice per tile: the bound is loose (2-6x on the bench's scenes, since most pixels
stop early or fall outside the ellipse), and ``np.empty`` memory is only made
resident where it is written; one dense prefix per worker touches no page that holds
no pair, while a slice per tile would touch a page (or a 2 MB huge page) per tile.
After the forward, ``compact_pairs`` gives each array's unused tail back
(``ndarray.resize``, a realloc that shrinks in place, no copy), so a cache holds only
the pairs it has: 5 bytes per pair in float32 with 16 x 16 tiles
(``pixel_index_dtype``). (One shared array in regions would need moving together
afterwards: 3-5 ms of serial copying per 6 cameras of ``rwref bench splat`` (b).)
Which worker stored a tile's pairs changes no result. ``PairList.flat()`` gives the
same pairs in one array, for reading and tests.

Changing nothing in the results: the backward computes the same floating-point
operations on the same G values as the one that recomputed them.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .pixel_box import pixel_range
from .tiles_numba import tile_lists

__all__ = ["PairList", "FlatPairs", "allocate_pairs", "compact_pairs", "pixel_index_dtype",
           "MAX_TILE_PIXELS"]

MAX_TILE_PIXELS = 1 << 16      # pixel indices inside a tile are stored in at most 16 bits


def pixel_index_dtype(tile_size: int):
    """The smallest unsigned type for a pixel index inside a tile: uint8 for the 16 x 16
    tiles of DESIGN.md (256 pixels; one byte less per pair to write and read, which
    made the forward 2-3 % faster), uint16 up to 256 x 256."""
    P = int(tile_size) * int(tile_size)
    if P > MAX_TILE_PIXELS:
        raise ValueError(f"tile_size {tile_size}: a tile must have at most "
                         f"{MAX_TILE_PIXELS} pixels (pixel indices are at most uint16)")
    return np.uint8 if P <= 256 else np.uint16


class FlatPairs(NamedTuple):
    """A PairList's pairs in one array: tile t's from ``pair_start[t]`` on."""
    pair_start: np.ndarray   # (tiles,) int64
    pixel: np.ndarray        # (pairs,) pixel index inside the tile
    G: np.ndarray            # (pairs,) exp(-sigma)
    entry_end: np.ndarray    # (M,) int64


class PairList(NamedTuple):
    pair_start: np.ndarray   # (tiles,) int64: first slot of each tile's pairs (worker's arrays)
    pixel: tuple             # per worker, (pairs_w,) uint8 or uint16: pixel index in the tile
    G: tuple                 # per worker, (pairs_w,) float: exp(-sigma) of the pair
    entry_end: np.ndarray    # (M,) int64: one past the last pair of each tile-list entry
    tile_worker: np.ndarray  # (tiles,) int64: the worker whose arrays hold the tile's pairs
    tile_rows: np.ndarray    # (tiles,) int64: the tile's entries with pairs (gradient rows)

    def flat(self, tile_offsets) -> FlatPairs:
        """The pairs of all workers in one array (worker 0's, then worker 1's, ...), with
        the slots moved to match; ``tile_offsets`` are the bins' (tiles + 1,) offsets."""
        sizes = np.array([a.shape[0] for a in self.G], np.int64)
        base = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        tile_base = base[self.tile_worker]
        entry_base = np.repeat(tile_base, np.diff(tile_offsets))
        return FlatPairs(self.pair_start + tile_base, np.concatenate(self.pixel),
                         np.concatenate(self.G), self.entry_end + entry_base)


@njit(parallel=True, cache=True)
def _capacity_kernel(tile_order, tiles, means2d, hx, hy, cap):
    # Over the tiles in the forward's interleaved order: prange splits it into one
    # contiguous share per thread, and in image order one thread would get the sky and
    # the other the ground. (b) of ``rwref bench splat``, six cameras, two threads:
    # 1.47 -> 0.83 ms (one thread: 1.59).
    offsets, ids, tiles_x, tile_size, width, height = tiles
    for k in prange(tile_order.shape[0]):
        t = tile_order[k]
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
    workers' shares ``chunks`` (workers + 1,) into ``tile_order``: worker w composites
    tiles tile_order[chunks[w]:chunks[w + 1]] into ``pixel[w]`` and ``G[w]``."""
    index_dtype = pixel_index_dtype(bins.tile_size)
    cap = np.empty(bins.num_tiles, np.int64)
    _capacity_kernel(tile_order, tile_lists(bins, width, height), means2d, hx, hy, cap)
    n_tiles = bins.num_tiles
    # Worker w gets the w-th interleaved group of tile_order (tiles w, w + k, w + 2k, ...;
    # composite_numba._interleaved_tile_order), so each worker samples the whole image.
    sizes = [len(range(w, n_tiles, workers)) for w in range(workers)]
    chunks = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    tile_worker = np.empty(n_tiles, np.int64)
    pixel, G = [], []
    for w in range(workers):
        share = tile_order[chunks[w]:chunks[w + 1]]
        tile_worker[share] = w
        n = int(cap[share].sum())
        pixel.append(np.empty(n, index_dtype))
        G.append(np.empty(n, dtype))
    pairs = PairList(np.zeros(n_tiles, np.int64), tuple(pixel), tuple(G),
                     np.empty(bins.flatten_ids.shape[0], np.int64), tile_worker,
                     np.zeros(n_tiles, np.int64))
    return pairs, chunks


def compact_pairs(pairs: PairList, ends) -> PairList:
    """Shrink each worker's arrays to the pairs it wrote (``ends[w]``), in place."""
    for w, n in enumerate(ends):
        pairs.pixel[w].resize(int(n), refcheck=False)    # a realloc: no copy of what is kept
        pairs.G[w].resize(int(n), refcheck=False)
    return pairs
