"""Tile binning: hand cases, a brute-force oracle, the stable depth order, bad input."""

import numpy as np
import pytest

from rwref.splat.fast.tiles_numba import bin_gaussians_numba
from rwref.splat.tiles import TileBins, bin_gaussians, gaussian_tile_ranges, tile_grid


def brute_force_bins(means2d, radii, depths, width, height, ts=16):
    """Per tile, a Python scan over all Gaussians, then sorted((depth, index))."""
    tx_n, ty_n = -(-width // ts), -(-height // ts)
    lists = []
    for ty in range(ty_n):
        for tx in range(tx_n):
            hits = []
            for i, ((u, v), (rx, ry)) in enumerate(zip(means2d, radii)):
                if rx <= 0 or ry <= 0:
                    continue
                x0 = min(max(int(np.floor(u / ts - rx / ts)), 0), tx_n)
                x1 = min(max(int(np.ceil(u / ts + rx / ts)), 0), tx_n)
                y0 = min(max(int(np.floor(v / ts - ry / ts)), 0), ty_n)
                y1 = min(max(int(np.ceil(v / ts + ry / ts)), 0), ty_n)
                if x0 <= tx < x1 and y0 <= ty < y1:
                    hits.append(i)
            lists.append(sorted(hits, key=lambda i: (depths[i], i)))
    return lists


def as_lists(bins: TileBins):
    return [bins.tile_ids(t).tolist() for t in range(bins.num_tiles)]


def test_tile_grid_rounds_up():
    assert tile_grid(20, 18) == (2, 2)
    assert tile_grid(352, 192) == (22, 12)
    assert tile_grid(16, 16) == (1, 1)
    with pytest.raises(ValueError, match="width"):
        tile_grid(0, 10)


def test_one_gaussian_hand_case():
    # u = 20, r = 5: x range [15, 25] -> tiles floor(15/16)=0 .. ceil(25/16)=2 (exclusive)
    # v = 40, r = 3: y range [37, 43] -> tiles 2 .. 3 (exclusive); image 48 x 64 -> 3 x 4 tiles
    bins = bin_gaussians(np.array([[20.0, 40.0]]), np.array([[5, 3]], np.int32),
                         np.array([1.0]), 48, 64)
    assert (bins.tiles_x, bins.tiles_y) == (3, 4)
    hit = [t for t in range(bins.num_tiles) if bins.tile_ids(t).size]
    assert hit == [2 * 3 + 0, 2 * 3 + 1]
    assert bins.tile_offsets[-1] == 2 and bins.flatten_ids.tolist() == [0, 0]


def test_culled_and_off_image_gaussians_are_not_binned():
    means = np.array([[10.0, 10.0], [10.0, 10.0], [-50.0, 10.0], [10.0, 200.0], [10.0, 10.0]])
    radii = np.array([[0, 0], [0, 4], [5, 5], [5, 5], [3, 3]], np.int32)
    bins = bin_gaussians(means, radii, np.arange(5.0), 32, 32)
    assert bins.flatten_ids.tolist() == [4]
    # negative coordinates clip to tile 0; the box of Gaussian 2 is empty after clipping
    tx0, tx1, _, _ = gaussian_tile_ranges(means, radii, 32, 32)
    assert tx0[2] == 0 and tx1[2] == 0


def test_equal_depths_are_ordered_by_index():
    # A plausible wrong implementation, np.argsort(depths) with the default
    # (unstable) quicksort, does not keep index order for ties in long arrays.
    rng = np.random.default_rng(0)
    n = 200
    depths = rng.choice([1.0, 2.0, 3.0], n)
    means = np.full((n, 2), 8.0)
    radii = np.full((n, 2), 4, np.int32)
    bins = bin_gaussians(means, radii, depths, 16, 16)
    expected = np.lexsort((np.arange(n), depths))
    assert bins.flatten_ids.tolist() == expected.tolist()
    assert np.argsort(depths).tolist() != expected.tolist()   # the wrong one differs here


def test_voxel_grid_head_on_matches_brute_force():
    # 6 x 5 columns of 3 voxels each seen head-on: every layer shares one depth.
    xs, ys, zs = np.meshgrid(np.arange(6) * 9.0 + 3, np.arange(5) * 9.0 + 2, [4.0, 5.0, 6.0],
                             indexing="ij")
    means = np.stack([xs.ravel(), ys.ravel()], 1)
    depths = zs.ravel()
    radii = np.full((means.shape[0], 2), 7, np.int32)
    bins = bin_gaussians(means, radii, depths, 50, 40)
    assert as_lists(bins) == brute_force_bins(means, radii, depths, 50, 40)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_scene_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    n, W, H = 120, 70, 45
    means = np.stack([rng.uniform(-30, W + 30, n), rng.uniform(-30, H + 30, n)], 1)
    radii = rng.integers(0, 25, (n, 2)).astype(np.int32)
    depths = np.round(rng.uniform(0, 5, n), 1)       # many ties
    bins = bin_gaussians(means, radii, depths, W, H)
    assert as_lists(bins) == brute_force_bins(means, radii, depths, W, H)
    assert np.all(np.diff(bins.tile_offsets) >= 0) and bins.tile_offsets[0] == 0
    assert bins.tile_offsets[-1] == bins.flatten_ids.size
    assert bins.flatten_ids.dtype == np.int64 and bins.tile_offsets.dtype == np.int64


def test_empty_scene():
    bins = bin_gaussians(np.zeros((0, 2)), np.zeros((0, 2), np.int32), np.zeros(0), 20, 18)
    assert bins.flatten_ids.size == 0 and bins.tile_offsets.tolist() == [0, 0, 0, 0, 0]


@pytest.mark.parametrize("binner", [bin_gaussians, bin_gaussians_numba])
def test_bad_input_is_named(binner):
    means, depths = np.zeros((3, 2)), np.zeros(3)
    with pytest.raises(TypeError, match="radii"):
        binner(means, np.zeros((3, 2)), depths, 16, 16)
    with pytest.raises(ValueError, match="depths"):
        binner(means, np.zeros((3, 2), np.int32), np.zeros(4), 16, 16)
    bad = means.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="means2d"):
        binner(bad, np.zeros((3, 2), np.int32), depths, 16, 16)
