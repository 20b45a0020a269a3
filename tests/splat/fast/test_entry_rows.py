"""The backward's per-entry rows (``entry_rows``): which entries own a row, and the
per-Gaussian sums against their NumPy twin and a hand-made case."""

import numpy as np
import pytest

from rwref.splat.fast import composite_numba
from rwref.splat.fast.entry_rows import composited_entries, reduce_rows, reduce_rows_numpy
from rwref.splat.fast.pair_list import PairList

from .._composite_scenes import random_scene


def test_reduce_rows_by_hand():
    ids = np.array([2, 0, 2, 2], np.int64)
    rows = np.arange(4 * 9, dtype=np.float64).reshape(4, 9)    # C = 2 colour channels
    g = reduce_rows(ids, rows, 4)
    want = np.zeros((4, 9))
    want[0] = rows[1]
    want[2] = rows[0] + rows[2] + rows[3]
    np.testing.assert_array_equal(g.dmeans2d, want[:, 0:2])
    np.testing.assert_array_equal(g.dconics, want[:, 2:5])
    np.testing.assert_array_equal(g.dopacities, want[:, 5])
    np.testing.assert_array_equal(g.ddepths, want[:, 6])
    np.testing.assert_array_equal(g.dcolors, want[:, 7:])
    assert all(a.flags.c_contiguous for a in g)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_reduce_rows_equals_its_numpy_twin_bitwise(dtype):
    """Both add each Gaussian's rows one by one in entry order: the same bits."""
    rng = np.random.default_rng(0)
    ids = rng.integers(0, 300, 5000)
    rows = rng.standard_normal((5000, 7 + 18)).astype(dtype)
    for a, b in zip(reduce_rows(ids, rows, 310), reduce_rows_numpy(ids, rows, 310)):
        assert a.dtype == dtype
        np.testing.assert_array_equal(a, b)


def test_composited_entries_by_hand():
    # Two tiles: tile 0 has entries 0, 1, 2 (pairs 0..3, none, 3..5); tile 1 is empty;
    # tile 2 has entry 3 with no pairs and entry 4 with pairs 5..6.
    offsets = np.array([0, 3, 3, 5])
    ids = np.array([7, 8, 9, 7, 4])
    pairs = PairList(np.array([0, 5, 5]), (np.zeros(6, np.uint8),), (np.zeros(6),),
                     np.array([3, 3, 5, 5, 6]), np.zeros(3, np.int64), np.array([2, 0, 1]))
    row_of_entry, row_ids = composited_entries(offsets, ids, pairs)
    np.testing.assert_array_equal(row_of_entry, [0, -1, 1, -1, 2])
    np.testing.assert_array_equal(row_ids, [7, 9, 4])


def test_composited_entries_of_a_render_match_the_pairs():
    scene = random_scene(np.random.default_rng(1), 300, 60, 40, channels=3, std=(0.7, 5.0))
    _, cache = composite_numba.composite_forward(**scene)
    bins = cache.bins
    row_of_entry, row_ids = composited_entries(bins.tile_offsets, bins.flatten_ids, cache.pairs)
    pl = cache.pairs.flat(bins.tile_offsets)
    live = row_of_entry >= 0
    assert 0 < live.sum() < live.size                 # some entries composite nothing
    start = np.concatenate([[0], pl.entry_end[:-1]])
    first = bins.tile_offsets[:-1][np.diff(bins.tile_offsets) > 0]
    start[first] = pl.pair_start[np.flatnonzero(np.diff(bins.tile_offsets) > 0)]
    np.testing.assert_array_equal(live, pl.entry_end > start)
    np.testing.assert_array_equal(row_of_entry[live], np.arange(live.sum()))
    np.testing.assert_array_equal(row_ids, bins.flatten_ids[live])
    # The forward's per-tile counts number the same rows the backward writes.
    per_tile = np.add.reduceat(live, bins.tile_offsets[:-1]) * (np.diff(bins.tile_offsets) > 0)
    np.testing.assert_array_equal(cache.pairs.tile_rows, per_tile)


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="rows: expected shape"):
        reduce_rows(np.zeros(3, np.int64), np.zeros((3, 5)), 4)
    with pytest.raises(ValueError, match=r"ids: expected shape \(3,\)"):
        reduce_rows(np.zeros(2, np.int64), np.zeros((3, 9)), 4)
    with pytest.raises(ValueError, match=r"ids: values must lie in \[0, 4\)"):
        reduce_rows(np.array([0, 4, 1]), np.zeros((3, 9)), 4)
    pairs = PairList(np.zeros(2, np.int64), (np.zeros(0, np.uint8),), (np.zeros(0),),
                     np.zeros(3), np.zeros(2, np.int64), np.zeros(2, np.int64))
    with pytest.raises(ValueError, match="pairs: entry_end"):
        composited_entries(np.array([0, 2, 4]), np.zeros(4, np.int64), pairs)
