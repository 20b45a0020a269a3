"""Parity of the Numba compositor with the NumPy reference (one contract, two backends).

Outputs and every gradient must agree to 1e-5 (float32) and 1e-10 (float64),
relative to the largest entry of each array (or absolutely below 1). The
discrete decisions (which Gaussians are skipped, where each pixel stops) must
agree exactly: ``last_count`` and ``n_visited`` are compared with ``==``.
Scenes: heavy overlap, a voxel grid seen head-on (many equal depths),
Gaussians straddling tile borders and the image edge, and early termination.
"""

import os
import sys

import numba
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(__file__)))  # tests/splat: _composite_scenes
from _composite_scenes import make_scene, random_covariances, random_scene  # noqa: E402
from rwref.splat import composite  # noqa: E402
from rwref.splat.fast import composite_numba  # noqa: E402
from rwref.splat.fast.pixel_box import cut_and_box  # noqa: E402

TOL = {np.float32: 1e-5, np.float64: 1e-10}
DTYPES = [pytest.param(np.float32, id="f32"), pytest.param(np.float64, id="f64")]


def voxel_grid_head_on(rng, dtype, nx=14, ny=10, nz=5, width=64, height=48):
    """A 3D lattice seen head-on by a pinhole camera: each layer shares one depth."""
    f, size = 40.0, 0.5
    X, Y, Z = np.meshgrid((np.arange(nx) - nx / 2 + 0.5) * size, (np.arange(ny) - ny / 2 + 0.5)
                          * size, 4.0 + np.arange(nz) * size, indexing="ij")
    X, Y, Z = X.ravel(), Y.ravel(), Z.ravel()
    means = np.stack([f * X / Z + width / 2, f * Y / Z + height / 2], 1)
    std = f * 0.3 * size / Z
    cov = (std ** 2)[:, None, None] * np.eye(2)
    n = means.shape[0]
    return make_scene(means, cov, rng.uniform(0.1, 0.9, n), rng.uniform(0, 1, (n, 5)), Z,
                      width, height, rng.uniform(0, 1, 5), dtype)


def straddling(rng, dtype, n=150, width=50, height=37):
    """Means within 3 px of tile borders (multiples of 16) and of the image edge."""
    borders_x = np.array([0.0, 16.0, 32.0, 48.0, width])
    borders_y = np.array([0.0, 16.0, 32.0, height])
    means = np.stack([rng.choice(borders_x, n) + rng.uniform(-3, 3, n),
                      rng.choice(borders_y, n) + rng.uniform(-3, 3, n)], 1)
    return make_scene(means, random_covariances(rng, n, 1.0, 7.0), rng.uniform(0.05, 0.99, n),
                      rng.uniform(-1, 1, (n, 3)), rng.uniform(1, 10, n), width, height,
                      rng.uniform(0, 1, 3), dtype)


def early_stop(rng, dtype, n=120, width=40, height=33):
    """Dense, nearly opaque layers: most pixels stop early."""
    means = rng.uniform(-5, [width + 5, height + 5], (n, 2))
    return make_scene(means, random_covariances(rng, n, 4.0, 12.0), rng.uniform(0.9, 0.9995, n),
                      rng.uniform(-1, 1, (n, 3)), np.round(rng.uniform(1, 10, n), 0), width,
                      height, rng.uniform(0, 1, 3), dtype)


def needles(rng, dtype, n=120, width=48, height=40):
    """Very anisotropic splats (std 0.3-1 px by 5-150 px): the kernel's pixel box is then
    the whole tile or just within its float32 error budget (see pixel_box._MAX_ANISOTROPY)."""
    std = np.stack([rng.uniform(0.3, 1.0, n), np.exp(rng.uniform(np.log(5), np.log(150), n))], 1)
    theta = rng.uniform(0, np.pi, n)
    c, s = np.cos(theta), np.sin(theta)
    R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], 1)
    cov = R @ (std[:, :, None] ** 2 * np.eye(2)) @ np.swapaxes(R, 1, 2) + 0.3 * np.eye(2)
    means = rng.uniform(-10, [width + 10, height + 10], (n, 2))
    return make_scene(means, cov, rng.uniform(0.05, 0.99, n), rng.uniform(-1, 1, (n, 3)),
                      rng.uniform(1, 10, n), width, height, rng.uniform(0, 1, 3), dtype)


def heavy_overlap(rng, dtype):
    return random_scene(rng, 400, 64, 48, channels=4, dtype=dtype, std=(2.0, 10.0),
                        opacity=(0.05, 0.99), depth_step=0.5)


def small(rng, dtype):
    return random_scene(rng, 40, 24, 20, channels=3, dtype=dtype, std=(1.0, 6.0))


def stopped_early(cache):
    """Pixels that left their tile list before its end (the early stop)."""
    bins = cache.bins
    per_tile = np.diff(bins.tile_offsets).reshape(bins.tiles_y, bins.tiles_x)
    length = np.repeat(np.repeat(per_tile, 16, 0), 16, 1)[:cache.height, :cache.width]
    return cache.n_visited < length


def assert_close(name, got, ref, tol):
    scale = max(1.0, float(np.abs(ref).max(initial=0.0)))
    err = float(np.abs(got.astype(np.float64) - ref.astype(np.float64)).max(initial=0.0))
    assert err <= tol * scale, f"{name}: max abs diff {err:.3e} > {tol:g} * {scale:.3g}"


def check_parity(scene, dtype, rng):
    out_r, cache_r = composite.composite_forward(**scene)
    out_n, cache_n = composite_numba.composite_forward(**scene)
    tol = TOL[dtype]
    for name in out_r._fields:
        assert getattr(out_n, name).dtype == dtype
        assert_close(name, getattr(out_n, name), getattr(out_r, name), tol)
    np.testing.assert_array_equal(cache_n.last_count, cache_r.last_count)
    np.testing.assert_array_equal(cache_n.n_visited, cache_r.n_visited)
    assert_close("T_final", cache_n.T_final, cache_r.T_final, tol)
    cot = [rng.standard_normal(x.shape).astype(dtype) for x in out_r]
    g_r = composite.composite_backward(*cot, cache_r)
    g_n = composite_numba.composite_backward(*cot, cache_n)
    g_x = composite_numba.composite_backward(*cot, cache_r)   # caches are interchangeable
    for name in g_r._fields:
        assert getattr(g_n, name).dtype == dtype
        assert_close(name, getattr(g_n, name), getattr(g_r, name), tol)
        assert_close(name + " (numpy cache)", getattr(g_x, name), getattr(g_r, name), tol)
    return cache_r


@pytest.mark.parametrize("dtype", DTYPES)
def test_parity_small(dtype):
    check_parity(small(np.random.default_rng(0), dtype), dtype, np.random.default_rng(1))


@pytest.mark.slow
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("make", [heavy_overlap, voxel_grid_head_on, straddling, early_stop,
                                  needles],
                         ids=["overlap", "voxels_head_on", "straddling", "early_stop", "needles"])
def test_parity(make, dtype):
    rng = np.random.default_rng(2)
    scene = make(rng, dtype)
    cache = check_parity(scene, dtype, rng)
    if make is voxel_grid_head_on:
        d = scene["depths"]
        assert np.unique(d).size == 5 and d.size == 700            # many equal depths
    if make is early_stop:
        assert stopped_early(cache).mean() > 0.5                     # most pixels stop early
    if make is needles:       # both the pixel-box test and its whole-tile fallback are used
        _, hx, _ = cut_and_box(scene["conics"], scene["opacities"])
        assert np.isinf(hx).any() and np.isfinite(hx).any()
    if make is straddling:
        assert cache.last_count[:, -1].any() and cache.last_count[-1, :].any()


@pytest.mark.slow
def test_numba_is_independent_of_the_thread_count():
    rng = np.random.default_rng(4)
    scene = heavy_overlap(rng, np.float32)
    old = numba.get_num_threads()
    try:
        results = []
        for threads in sorted({1, numba.config.NUMBA_NUM_THREADS}):
            numba.set_num_threads(threads)
            out, cache = composite_numba.composite_forward(**scene)
            g = composite_numba.composite_backward(
                *[np.ones_like(x) for x in out], cache)
            results.append(list(out) + list(g))
    finally:
        numba.set_num_threads(old)
    for a, b in zip(results[0], results[-1]):
        np.testing.assert_array_equal(a, b)     # per-entry rows + serial reduce: bitwise


def test_serial_and_parallel_drivers_agree_bitwise(monkeypatch):
    scene = small(np.random.default_rng(6), np.float64)
    out_s, cache_s = composite_numba.composite_forward(**scene)
    cot = [np.random.default_rng(7).standard_normal(x.shape) for x in out_s]
    g_s = composite_numba.composite_backward(*cot, cache_s)
    monkeypatch.setattr(composite_numba, "PARALLEL_MIN_INTERSECTIONS", 0)
    assert composite_numba._use_threads(cache_s.bins) == (numba.get_num_threads() > 1)
    out_p, cache_p = composite_numba.composite_forward(**scene)
    g_p = composite_numba.composite_backward(*cot, cache_p)
    for a, b in zip(list(out_s) + list(g_s), list(out_p) + list(g_p)):
        np.testing.assert_array_equal(a, b)
