"""The composited pairs the Numba forward records (``pair_list``): exactly the pairs the
reference composites, with its G values, inside the per-tile slices."""

import numpy as np
import pytest

from rwref.splat import composite
from rwref.splat.composite import ALPHA_MAX
from rwref.splat.fast import composite_numba
from rwref.splat.fast.exp_neg import exp_neg

from .._composite_scenes import random_scene


def _scene(dtype, n=150, seed=3):
    return random_scene(np.random.default_rng(seed), n, 40, 35, channels=3, dtype=dtype,
                        std=(0.7, 5.0))


def _expected_pairs(cache):
    """Brute force in NumPy: per (tile-list entry, pixel) of each tile, composited or not,
    replaying the reference's alpha test and early stop one pixel at a time."""
    bins = cache.bins
    dt = cache.means2d.dtype.type
    want = {}
    for t in range(bins.num_tiles):
        ty, tx = divmod(t, bins.tiles_x)
        x0, y0 = tx * 16, ty * 16
        tw, th = min(x0 + 16, cache.width) - x0, min(y0 + 16, cache.height) - y0
        ids = bins.flatten_ids[bins.tile_offsets[t]:bins.tile_offsets[t + 1]]
        for r in range(th):
            for x in range(tw):
                last = cache.last_count[y0 + r, x0 + x]
                for m in range(last):                  # composited entries are all < last
                    g = ids[m]
                    dx = dt(x0 + x + 0.5) - cache.means2d[g, 0]
                    dy = dt(y0 + r + 0.5) - cache.means2d[g, 1]
                    a, b, c = cache.conics[g]
                    sigma = dt(0.5) * (a * dx * dx + c * dy * dy) + b * dx * dy
                    if not sigma >= 0:
                        continue
                    G = dt(exp_neg(sigma, dt))
                    alpha = min(cache.opacities[g] * G, dt(ALPHA_MAX))
                    if alpha >= dt(1.0 / 255.0):
                        want[(t, m, r * tw + x)] = G
    return want


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_recorded_pairs_are_the_composited_pairs(dtype):
    scene = _scene(dtype)
    _, cache = composite_numba.composite_forward(**scene)
    bins = cache.bins
    pl = cache.pairs.flat(bins.tile_offsets)
    got = {}
    for t in range(bins.num_tiles):
        start, end = bins.tile_offsets[t], bins.tile_offsets[t + 1]
        k = pl.pair_start[t]
        for m in range(end - start):
            k_end = pl.entry_end[start + m]
            assert k <= k_end                                   # entries in order
            for j in range(k, k_end):
                key = (t, m, int(pl.pixel[j]))
                assert key not in got                                       # no repeats
                got[key] = pl.G[j]
            k = k_end
    want = _expected_pairs(cache)
    assert len(want) > 500 and set(got) == set(want)
    worst = max(abs(float(got[k]) - float(want[k])) for k in want)
    assert worst <= (1e-7 if dtype == np.float32 else 1e-15)


def test_reference_cache_has_no_pairs_and_still_feeds_the_numba_backward():
    scene = _scene(np.float64, seed=4)
    out, c_ref = composite.composite_forward(**scene)
    assert "pairs" not in c_ref._fields
    _, c_nb = composite_numba.composite_forward(**scene)
    cot = [np.random.default_rng(5).standard_normal(x.shape) for x in out]
    g_ref = composite_numba.composite_backward(*cot, c_ref)   # pairs rebuilt from the inputs
    g_nb = composite_numba.composite_backward(*cot, c_nb)
    for a, b in zip(g_ref, g_nb):
        np.testing.assert_array_equal(a, b)


def test_tiles_use_disjoint_slots_inside_the_list_and_big_tiles_are_refused():
    scene = _scene(np.float32, n=400, seed=6)
    _, cache = composite_numba.composite_forward(**scene)
    bins = cache.bins
    pl = cache.pairs.flat(bins.tile_offsets)
    spans = []
    for t in range(bins.num_tiles):
        start, end = bins.tile_offsets[t], bins.tile_offsets[t + 1]
        if end > start:
            spans.append((int(pl.pair_start[t]), int(pl.entry_end[end - 1])))
    spans.sort()
    assert sum(b - a for a, b in spans) > 1000
    assert all(a <= b for a, b in spans) and spans[-1][1] <= pl.G.shape[0]
    assert all(b0 <= a1 for (_, b0), (a1, _) in zip(spans, spans[1:]))   # no overlaps
    assert sum(b - a for a, b in spans) == pl.G.shape[0] == pl.pixel.shape[0]   # no gaps
    from rwref.splat.fast.pair_list import allocate_pairs
    big = bins._replace(tile_size=512)
    with pytest.raises(ValueError, match="tile_size 512"):
        allocate_pairs(big, cache.means2d, np.zeros(0), np.zeros(0), 40, 35, np.float32,
                       np.arange(1), 1)


def test_pixel_index_type_follows_the_tile_size_and_both_give_the_reference():
    """16 x 16 tiles store one-byte pixel indices, 32 x 32 tiles two-byte ones (1024
    pixels do not fit a byte); both give the reference's outputs and gradients."""
    from rwref.splat.fast.pair_list import pixel_index_dtype
    assert pixel_index_dtype(16) == np.uint8 and pixel_index_dtype(17) == np.uint16
    assert pixel_index_dtype(256) == np.uint16
    scene = random_scene(np.random.default_rng(8), 200, 70, 45, channels=3, dtype=np.float64,
                         std=(0.7, 5.0))
    for tile_size, kind in ((16, np.uint8), (32, np.uint16)):
        out_nb, c_nb = composite_numba.composite_forward(**scene, tile_size=tile_size)
        out_np, c_np = composite.composite_forward(**scene, tile_size=tile_size)
        pixel = c_nb.pairs.flat(c_nb.bins.tile_offsets).pixel
        assert pixel.dtype == kind
        assert pixel.max() > (200 if tile_size == 32 else 100)   # the indices are used
        for a, b in zip(out_nb, out_np):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)
        cot = [np.random.default_rng(9).standard_normal(x.shape) for x in out_np]
        for a, b in zip(composite_numba.composite_backward(*cot, c_nb),
                        composite.composite_backward(*cot, c_np)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)
