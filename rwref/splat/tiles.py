"""Tile binning for the splatting rasterizer (DESIGN.md §4 "Splatting").

Before Eq. 4-5 can be composited, every pixel needs the list of Gaussians that
may cover it, front to back. Like 3DGS and gsplat we do this per 16 x 16 tile,
not per pixel:

1. Each projected Gaussian i has a centre ``means2d[i] = (u, v)`` and a per-axis
   box half-size ``radii[i] = (r_x, r_y)`` (from the projection, Eq. 3: 3.33
   standard deviations, rounded up). Its tile range is the half-open box

       tx in [floor(u/ts - r_x/ts), ceil(u/ts + r_x/ts)),  clipped to [0, tiles_x]
       ty in [floor(v/ts - r_y/ts), ceil(v/ts + r_y/ts)),  clipped to [0, tiles_y]

   exactly as gsplat's ``isect_tiles`` computes it. A Gaussian with a zero
   radius on either axis was culled and is not binned.
2. Every (tile, Gaussian) pair is an *intersection*. We sort the intersections
   by tile, then by depth (camera z), then by Gaussian index. The index
   tie-break matters: a voxel grid seen head-on has many Gaussians at exactly
   the same depth, and an unstable sort would make the image depend on the
   sort algorithm.
3. The result is flat, like gsplat's ``isect_offsets`` / ``flatten_ids``, in
   compressed-sparse-row form: tile ``t = ty * tiles_x + tx`` owns

       flatten_ids[tile_offsets[t] : tile_offsets[t + 1]]

   (gsplat's ``isect_offsets[ty, tx]`` is our ``tile_offsets[:-1]`` reshaped to
   ``(tiles_y, tiles_x)``).

Shapes: means2d (N, 2), radii (N, 2) integer, depths (N,) -> tile_offsets
(tiles_y * tiles_x + 1,) int64, flatten_ids (M,) int64 with M intersections.

Binning is piecewise constant in its inputs: it has no gradient, and its
non-differentiable points are where ``u +- r_x`` or ``v +- r_y`` crosses a
multiple of the tile size (a Gaussian enters or leaves a tile), and where two
depths cross (the order changes).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array, check_shape

__all__ = ["TileBins", "TILE_SIZE", "tile_grid", "gaussian_tile_ranges", "check_bin_inputs",
           "bin_gaussians"]

TILE_SIZE = 16


class TileBins(NamedTuple):
    """Sorted tile-Gaussian intersections in CSR form (see module docstring)."""
    tile_offsets: np.ndarray   # (tiles_y * tiles_x + 1,) int64
    flatten_ids: np.ndarray    # (M,) int64 Gaussian indices, per tile front to back
    tiles_x: int
    tiles_y: int
    tile_size: int

    @property
    def num_tiles(self) -> int:
        return self.tiles_x * self.tiles_y

    def tile_ids(self, t: int) -> np.ndarray:
        """The Gaussian indices of tile ``t`` (row-major), front to back."""
        return self.flatten_ids[self.tile_offsets[t]:self.tile_offsets[t + 1]]


def tile_grid(width: int, height: int, tile_size: int = TILE_SIZE) -> tuple[int, int]:
    """Number of tiles (tiles_x, tiles_y) covering a width x height image."""
    for name, v in (("width", width), ("height", height), ("tile_size", tile_size)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v <= 0:
            raise ValueError(f"{name}: expected a positive int, got {v!r}")
    return (int(width) + tile_size - 1) // tile_size, (int(height) + tile_size - 1) // tile_size


def gaussian_tile_ranges(means2d: np.ndarray, radii: np.ndarray, width: int, height: int,
                         tile_size: int = TILE_SIZE):
    """Per-Gaussian half-open tile box ``(tx0, tx1, ty0, ty1)``, each (N,) int64.

    Culled Gaussians (a radius <= 0 on either axis) get an empty box. The box is
    computed in float64 from ``u / ts -+ r / ts`` (gsplat's expression).
    """
    tiles_x, tiles_y = tile_grid(width, height, tile_size)
    u = means2d[:, 0].astype(np.float64) / tile_size
    v = means2d[:, 1].astype(np.float64) / tile_size
    rx = radii[:, 0].astype(np.float64) / tile_size
    ry = radii[:, 1].astype(np.float64) / tile_size
    tx0 = np.clip(np.floor(u - rx), 0, tiles_x).astype(np.int64)
    tx1 = np.clip(np.ceil(u + rx), 0, tiles_x).astype(np.int64)
    ty0 = np.clip(np.floor(v - ry), 0, tiles_y).astype(np.int64)
    ty1 = np.clip(np.ceil(v + ry), 0, tiles_y).astype(np.int64)
    culled = (radii[:, 0] <= 0) | (radii[:, 1] <= 0)
    tx1[culled] = tx0[culled]
    ty1[culled] = ty0[culled]
    return tx0, tx1, ty0, ty1


def check_bin_inputs(means2d: np.ndarray, radii: np.ndarray, depths: np.ndarray) -> None:
    """The entry checks of both binners: shapes, an integer radii array, finite floats."""
    dims = check_array("means2d", means2d, ("N", 2))
    check_shape("radii", radii, ("N", 2), dims)
    if radii.dtype.kind not in "iu":
        raise TypeError(f"radii: expected an integer array, got {radii.dtype}")
    check_array("depths", depths, ("N",), dims)


def bin_gaussians(means2d: np.ndarray, radii: np.ndarray, depths: np.ndarray, width: int,
                  height: int, tile_size: int = TILE_SIZE) -> TileBins:
    """Bin Gaussians into tiles, sorted by (tile, depth, index). Vectorised NumPy.

    means2d (N, 2) float, radii (N, 2) integer (0 = culled), depths (N,) float.
    Returns :class:`TileBins`.
    """
    check_bin_inputs(means2d, radii, depths)
    tiles_x, tiles_y = tile_grid(width, height, tile_size)

    tx0, tx1, ty0, ty1 = gaussian_tile_ranges(means2d, radii, width, height, tile_size)
    # Visit the Gaussians front to back (a *stable* sort: equal depths keep index order),
    # emit each one's tiles, then sort the intersections by tile with a stable sort. Within
    # a tile they stay front to back, ties by index.
    by_depth = np.argsort(depths, kind="stable")
    tx0, tx1, ty0, ty1 = tx0[by_depth], tx1[by_depth], ty0[by_depth], ty1[by_depth]
    box_w = tx1 - tx0
    counts = box_w * (ty1 - ty0)                      # intersections per Gaussian
    total = int(counts.sum())

    # One row per intersection: which Gaussian, and which tile of its box.
    gauss = np.repeat(by_depth.astype(np.int64), counts)
    first = np.cumsum(counts) - counts                # where each Gaussian's rows start
    local = np.arange(total, dtype=np.int64) - np.repeat(first, counts)
    w = np.maximum(np.repeat(box_w, counts), 1)
    tile = (np.repeat(ty0, counts) + local // w) * tiles_x + np.repeat(tx0, counts) + local % w

    # Stable sort by tile. With < 65536 tiles a uint16 key lets NumPy use a radix sort (O(M)).
    key = tile.astype(np.uint16) if tiles_x * tiles_y <= 65536 else tile
    flatten_ids = gauss[np.argsort(key, kind="stable")]
    offsets = np.zeros(tiles_x * tiles_y + 1, dtype=np.int64)
    np.cumsum(np.bincount(tile, minlength=tiles_x * tiles_y), out=offsets[1:])
    return TileBins(offsets, flatten_ids, tiles_x, tiles_y, int(tile_size))
