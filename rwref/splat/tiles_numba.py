"""Tile binning as a Numba counting sort: the fast twin of ``tiles.bin_gaussians``.

Same contract and the same :class:`~rwref.splat.tiles.TileBins`, entry for entry
(``tests/splat/test_tiles_numba.py``). The NumPy reference emits one row per
(tile, Gaussian) intersection with ``np.repeat`` and then sorts the rows by tile;
here the tiles are the buckets of a counting sort, which needs no sort at all:

1. visit the Gaussians in depth order (ties by index, as the reference's stable
   argsort; ``depth_order``) and count each tile's intersections;
2. prefix sums of the counts give ``tile_offsets``;
3. visit them again in depth order and append each Gaussian to every tile of its
   box. Within a tile the Gaussians then arrive front to back, ties by index,
   which is exactly the order the reference's stable sort by tile keeps.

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

import numpy as np
from numba import njit

from .tiles import TILE_SIZE, TileBins, check_bin_inputs, tile_grid

__all__ = ["bin_gaussians_numba", "depth_order"]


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


@njit(cache=True)
def _counting_sort(means2d, radii, by_depth, tiles_x, tiles_y, tile_size, inv_tile):
    n_tiles = tiles_x * tiles_y
    offsets = np.zeros(n_tiles + 1, np.int64)
    boxes = np.empty((by_depth.shape[0], 4), np.int64)   # pass 1's boxes, reused by pass 3
    for g in range(by_depth.shape[0]):                 # 1. count (any order will do)
        tx0, tx1, ty0, ty1 = _tile_box(means2d, radii, g, tiles_x, tiles_y, tile_size,
                                        inv_tile)
        boxes[g, 0], boxes[g, 1], boxes[g, 2], boxes[g, 3] = tx0, tx1, ty0, ty1
        for ty in range(ty0, ty1):
            for tx in range(tx0, tx1):
                offsets[ty * tiles_x + tx + 1] += 1
    for t in range(n_tiles):                            # 2. prefix sums
        offsets[t + 1] += offsets[t]
    cursor = offsets[:n_tiles].copy()
    flatten_ids = np.empty(offsets[n_tiles], np.int64)
    for j in range(by_depth.shape[0]):                  # 3. fill, front to back
        g = by_depth[j]
        for ty in range(boxes[g, 2], boxes[g, 3]):
            for tx in range(boxes[g, 0], boxes[g, 1]):
                t = ty * tiles_x + tx
                flatten_ids[cursor[t]] = g
                cursor[t] += 1
    return offsets, flatten_ids


def depth_order(depths: np.ndarray) -> np.ndarray:
    """Indices sorted by (depth, index): what ``np.argsort(depths, kind="stable")`` gives.

    For float32 depths the pair is packed into one unique uint64 key, depth bits above
    (mapped so that unsigned order is float order; -0.0 is first made +0.0, which the
    float comparison holds equal to it) and the index below, and the keys are sorted
    with NumPy's default sort: unique keys need no stable sort, and it was 5x faster than
    the stable argsort for 20k depths (0.25 against 1.25 ms, session 7). float64 depths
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
    offsets, flatten_ids = _counting_sort(np.ascontiguousarray(means2d),
                                          np.ascontiguousarray(radii, dtype=np.int64), by_depth,
                                          tiles_x, tiles_y, int(tile_size),
                                          _exact_inverse(tile_size))
    return TileBins(offsets, flatten_ids, tiles_x, tiles_y, int(tile_size))
