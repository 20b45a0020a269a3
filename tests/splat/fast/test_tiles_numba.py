"""The Numba counting-sort binning against its NumPy twin (tiles.bin_gaussians)."""

import numpy as np
import pytest

from rwref.splat.fast.tiles_numba import bin_gaussians_numba
from rwref.splat.tiles import bin_gaussians


def _assert_same_bins(means, radii, depths, width, height, tile_size=16):
    ref = bin_gaussians(means, radii, depths, width, height, tile_size)
    got = bin_gaussians_numba(means, radii, depths, width, height, tile_size)
    np.testing.assert_array_equal(got.tile_offsets, ref.tile_offsets)
    np.testing.assert_array_equal(got.flatten_ids, ref.flatten_ids)
    assert (got.tiles_x, got.tiles_y, got.tile_size) == (ref.tiles_x, ref.tiles_y, ref.tile_size)
    assert got.flatten_ids.dtype == np.int64 and got.tile_offsets.dtype == np.int64
    return got


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_random_scenes_equal_the_reference(seed, dtype):
    # centres off the image, culled radii (0 on one axis), huge radii, many depth ties
    rng = np.random.default_rng(seed)
    n, W, H = 3000, 352, 192
    means = np.stack([rng.uniform(-80, W + 80, n), rng.uniform(-80, H + 80, n)], 1).astype(dtype)
    radii = rng.integers(0, 40, (n, 2)).astype(np.int32)
    radii[rng.random(n) < 0.05] *= 10
    depths = np.round(rng.uniform(0.5, 4.0, n), 1).astype(dtype)
    bins = _assert_same_bins(means, radii, depths, W, H)
    assert bins.flatten_ids.size > n                    # many Gaussians span several tiles


def test_box_edges_on_tile_multiples():
    # u +- r landing exactly on multiples of the tile size, where floor/ceil decide
    u = np.array([16.0, 32.0, 15.5, 48.0, 0.0, 63.99])
    means = np.stack([u, u[::-1]], 1)
    radii = np.array([[16, 16], [8, 16], [1, 1], [16, 32], [16, 1], [1, 16]], np.int64)
    _assert_same_bins(means, radii, np.zeros(6), 64, 64)


@pytest.mark.parametrize("tile_size", [12, 13, 32])
def test_other_tile_sizes_divide_or_multiply_exactly(tile_size):
    """A power of two (32) takes the reciprocal multiply, 12 and 13 divide: the boxes agree
    bit for bit either way, also where u +- r lands on tile multiples."""
    rng = np.random.default_rng(tile_size)
    n, W, H = 2000, 352, 192
    u = np.concatenate([rng.uniform(-40, W + 40, n), np.arange(0, W, tile_size) + 0.0])
    v = np.concatenate([rng.uniform(-40, H + 40, n),
                        np.resize(np.arange(0, H, tile_size), u.size - n)])
    radii = np.concatenate([rng.integers(0, 30, (n, 2)),
                            np.full((u.size - n, 2), tile_size)]).astype(np.int32)
    depths = np.round(rng.uniform(0.5, 4.0, u.size), 1)
    bins = _assert_same_bins(np.stack([u, v], 1) / 3.0 * 3.0, radii, depths, W, H, tile_size)
    assert bins.flatten_ids.size > n


def test_voxel_grid_head_on_and_odd_sizes():
    xs, ys, zs = np.meshgrid(np.arange(12) * 5.0 + 1, np.arange(9) * 5.0, [4.0, 5.0, 6.0],
                             indexing="ij")
    means = np.stack([xs.ravel(), ys.ravel()], 1)
    radii = np.full((means.shape[0], 2), 7, np.uint8)
    _assert_same_bins(means, radii, zs.ravel(), 61, 47, tile_size=8)


def test_empty_and_all_culled():
    _assert_same_bins(np.zeros((0, 2)), np.zeros((0, 2), np.int32), np.zeros(0), 20, 18)
    _assert_same_bins(np.ones((4, 2)), np.zeros((4, 2), np.int32), np.arange(4.0), 20, 18)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_depth_order_is_the_stable_argsort(dtype):
    """Ties by index, negative depths, -0.0 beside +0.0 (equal as floats), huge and tiny."""
    from rwref.splat.fast.tiles_numba import depth_order
    rng = np.random.default_rng(0)
    d = np.round(rng.uniform(-5, 5, 4000), 1)
    d[:6] = [0.0, -0.0, 0.0, -0.0, 3e38 if dtype == np.float32 else 1e300, -1e-40]
    d = d.astype(dtype)
    got = depth_order(d)
    assert got.dtype == np.int64
    np.testing.assert_array_equal(got, np.argsort(d, kind="stable"))
    assert depth_order(np.zeros(0, dtype)).shape == (0,)


@pytest.mark.parametrize("parts", [1, 2, 3, 7])
def test_any_number_of_parts_gives_the_reference_bins(parts):
    """The parallel counting sort splits the depth order into parts (one per thread):
    the bins must not depend on how many, including parts that hold no Gaussian."""
    from rwref.splat.fast import tiles_numba
    rng = np.random.default_rng(11)
    n, W, H = 5000, 352, 192
    means = np.stack([rng.uniform(-40, W + 40, n), rng.uniform(-40, H + 40, n)], 1)
    radii = rng.integers(0, 30, (n, 2)).astype(np.int64)
    depths = np.round(rng.uniform(0.5, 4.0, n), 1)              # many ties
    ref = bin_gaussians(means, radii, depths, W, H, 16)
    by_depth = tiles_numba.depth_order(depths)
    offsets, ids = tiles_numba._counting_sort(means, radii, by_depth, ref.tiles_x, ref.tiles_y,
                                              16, 1.0 / 16, parts)
    np.testing.assert_array_equal(offsets, ref.tile_offsets)
    np.testing.assert_array_equal(ids, ref.flatten_ids)
    few = tiles_numba._counting_sort(means[:2], radii[:2], tiles_numba.depth_order(depths[:2]),
                                     ref.tiles_x, ref.tiles_y, 16, 1.0 / 16, parts)
    want = bin_gaussians(means[:2], radii[:2], depths[:2], W, H, 16)
    np.testing.assert_array_equal(few[1], want.flatten_ids)    # fewer Gaussians than parts


def test_large_scenes_take_the_parallel_path(monkeypatch):
    from rwref.splat.fast import tiles_numba
    seen = []
    real = tiles_numba._counting_sort
    monkeypatch.setattr(tiles_numba, "_counting_sort",
                        lambda *a: seen.append(a[-1]) or real(*a))
    rng = np.random.default_rng(12)
    n = tiles_numba.PARALLEL_MIN_GAUSSIANS
    means = rng.uniform(0, 100, (n, 2))
    radii = rng.integers(1, 9, (n, 2))
    depths = rng.uniform(1, 2, n)
    _assert_same_bins(means, radii, depths, 128, 96)
    _assert_same_bins(means[:100], radii[:100], depths[:100], 128, 96)
    import numba
    assert seen == [numba.get_num_threads(), 1]
