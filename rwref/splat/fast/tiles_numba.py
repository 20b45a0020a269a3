"""Tile binning as a Numba counting sort: the fast twin of ``tiles.bin_gaussians``.

Same contract and the same :class:`~rwref.splat.tiles.TileBins`, entry for entry
(``tests/splat/fast/test_tiles_numba.py``). The NumPy reference emits one row per
(tile, Gaussian) intersection with ``np.repeat`` and then sorts the rows by tile;
here the tiles are the buckets of a counting sort, which needs no sort at all:

1. visit the Gaussians in depth order (ties by index, as the reference's stable
   argsort; ``depth_order``) and count each tile's intersections;
2. prefix sums of the counts give ``tile_offsets``;
3. visit them again in depth order and append each Gaussian to every tile of its
   box. Within a tile the Gaussians then arrive front to back, ties by index,
   which is exactly the order the reference's stable sort by tile keeps.

Passes 1 and 3 run on both threads, each over one half of the depth order, with
its own counts and cursors; in step 2 each tile's slots go to the first half's
Gaussians, then the second's. That is the depth order again, so the bins are the
same for any number of threads (tested with 1, 2, 3 and 7 parts). (a) of ``rwref
bench splat``: the counting sort 1.17 -> 0.92 ms on two threads (docs/performance.md).

The tile box is the reference's float64 expression ``floor(u / ts - r / ts)``,
``ceil(u / ts + r / ts)`` clipped to the grid, computed with the same IEEE
operations (no fast-math), so the boxes agree bit for bit. For a power-of-two ts
(DESIGN.md's 16) the divisions are multiplications by 1 / ts: that reciprocal is
exact, so both are the correctly rounded value of the same real number, the same
bits (0.53 -> 0.32 ms per camera of (b), with pass 1's boxes kept for pass 3).

Why: on the (b) scene of ``rwref bench splat`` (62,509 Gaussians, 6 cameras) the
reference binning is a serial 4.2 ms per camera, about a fifth of the whole
two-thread compositor forward, and it limits how well that forward scales.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from numba import njit, prange

from ..tiles import TILE_SIZE, TileBins, check_bin_inputs, tile_grid

__all__ = ["bin_gaussians_numba", "depth_order", "TileLists", "tile_lists"]


class TileLists(NamedTuple):
    """The bins and the image size, as the compositor's kernels read them (one argument)."""
    offsets: np.ndarray      # (tiles + 1,) int64: TileBins.tile_offsets
    ids: np.ndarray          # (M,) int64: TileBins.flatten_ids
    tiles_x: int
    tile_size: int
    width: int
    height: int


def tile_lists(bins: TileBins, width: int, height: int) -> TileLists:
    return TileLists(bins.tile_offsets, bins.flatten_ids, int(bins.tiles_x), int(bins.tile_size),
                     int(width), int(height))


@njit(cache=True, inline="always")
def _tile_box(means2d, radii, g, tiles_x, tiles_y, tile_size, inv_tile):
    """Half-open tile box (tx0, tx1, ty0, ty1) of Gaussian g; empty if culled."""
    if radii[g, 0] <= 0 or radii[g, 1] <= 0:
        return 0, 0, 0, 0
    if inv_tile > 0.0:      # x * (1 / ts) is x / ts, bit for bit, when ts is a power of two
        u = np.float64(means2d[g, 0]) * inv_tile
        v = np.float64(means2d[g, 1]) * inv_tile
        rx = np.float64(radii[g, 0]) * inv_tile
        ry = np.float64(radii[g, 1]) * inv_tile
    else:
        u = np.float64(means2d[g, 0]) / tile_size
        v = np.float64(means2d[g, 1]) / tile_size
        rx = np.float64(radii[g, 0]) / tile_size
        ry = np.float64(radii[g, 1]) / tile_size
    tx0 = int(min(max(np.floor(u - rx), 0.0), tiles_x))
    tx1 = int(min(max(np.ceil(u + rx), 0.0), tiles_x))
    ty0 = int(min(max(np.floor(v - ry), 0.0), tiles_y))
    ty1 = int(min(max(np.ceil(v + ry), 0.0), tiles_y))
    return tx0, tx1, ty0, ty1


@njit(parallel=True, cache=True)
def _counting_sort(means2d, radii, by_depth, tiles_x, tiles_y, tile_size, inv_tile, parts):
    """The counting sort, its two passes parallel over ``parts`` consecutive pieces of the
    depth order. Tile t's list is part 0's Gaussians in t, then part 1's, ...: that is
    the depth order again, so the bins are the same for any number of parts."""
    n_tiles = tiles_x * tiles_y
    n = by_depth.shape[0]
    bounds = np.empty(parts + 1, np.int64)
    for k in range(parts + 1):
        bounds[k] = k * n // parts
    counts = np.zeros((parts, n_tiles), np.int64)
    boxes = np.empty((n, 4), np.int64)              # pass 1's boxes, reused by pass 3
    for k in prange(parts):                         # 1. count each part's intersections
        for j in range(bounds[k], bounds[k + 1]):
            g = by_depth[j]
            tx0, tx1, ty0, ty1 = _tile_box(means2d, radii, g, tiles_x, tiles_y, tile_size,
                                            inv_tile)
            boxes[g, 0], boxes[g, 1], boxes[g, 2], boxes[g, 3] = tx0, tx1, ty0, ty1
            for ty in range(ty0, ty1):
                for tx in range(tx0, tx1):
                    counts[k, ty * tiles_x + tx] += 1
    offsets = np.zeros(n_tiles + 1, np.int64)       # 2. prefix sums, tile-major, then part
    cursor = np.empty((parts, n_tiles), np.int64)
    for t in range(n_tiles):
        at = offsets[t]
        for k in range(parts):
            cursor[k, t] = at
            at += counts[k, t]
        offsets[t + 1] = at
    flatten_ids = np.empty(offsets[n_tiles], np.int64)
    for k in prange(parts):                         # 3. fill, front to back in each part
        for j in range(bounds[k], bounds[k + 1]):
            g = by_depth[j]
            for ty in range(boxes[g, 2], boxes[g, 3]):
                for tx in range(boxes[g, 0], boxes[g, 1]):
                    t = ty * tiles_x + tx
                    flatten_ids[cursor[k, t]] = g
                    cursor[k, t] += 1
    return offsets, flatten_ids


PARALLEL_MIN_GAUSSIANS = 4096    # below this one part (one thread) is faster


def depth_order(depths: np.ndarray) -> np.ndarray:
    """Indices sorted by (depth, index): what ``np.argsort(depths, kind="stable")`` gives.

    For float32 depths the pair is packed into one unique uint64 key, depth bits above
    (mapped so that unsigned order is float order; -0.0 is first made +0.0, which the
    float comparison holds equal to it) and the index below, and the keys are sorted
    with NumPy's default sort: unique keys need no stable sort, and it was 5x faster than
    the stable argsort for 20k depths (0.25 against 1.25 ms). float64 depths
    (the gradchecks) take the stable argsort.
    """
    n = depths.shape[0]
    if depths.dtype != np.float32 or n >= 1 << 32:
        return np.argsort(depths, kind="stable").astype(np.int64)
    bits = (depths + np.float32(0.0)).view(np.uint32).astype(np.uint64)
    negative = (bits & np.uint64(0x80000000)) != 0
    bits = np.where(negative, bits ^ np.uint64(0xFFFFFFFF), bits | np.uint64(0x80000000))
    keys = (bits << np.uint64(32)) | np.arange(n, dtype=np.uint64)
    keys.sort()
    return (keys & np.uint64(0xFFFFFFFF)).astype(np.int64)


def _exact_inverse(tile_size: int) -> float:
    """1 / tile_size if that is exact (a power of two), else 0 (divide instead)."""
    ts = int(tile_size)
    return 1.0 / ts if ts > 0 and ts & (ts - 1) == 0 else 0.0


def bin_gaussians_numba(means2d: np.ndarray, radii: np.ndarray, depths: np.ndarray, width: int,
                        height: int, tile_size: int = TILE_SIZE) -> TileBins:
    """Bin Gaussians into tiles, sorted by (tile, depth, index). Same as ``bin_gaussians``."""
    check_bin_inputs(means2d, radii, depths)
    tiles_x, tiles_y = tile_grid(width, height, tile_size)
    by_depth = depth_order(np.ascontiguousarray(depths))
    parts = numba.get_num_threads() if by_depth.shape[0] >= PARALLEL_MIN_GAUSSIANS else 1
    offsets, flatten_ids = _counting_sort(np.ascontiguousarray(means2d),
                                          np.ascontiguousarray(radii, dtype=np.int64), by_depth,
                                          tiles_x, tiles_y, int(tile_size),
                                          _exact_inverse(tile_size), parts)
    return TileBins(offsets, flatten_ids, tiles_x, tiles_y, int(tile_size))
