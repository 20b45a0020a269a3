"""Compositing, Eq. 4-5: hand-computed cases, a brute-force oracle, invariants, gradchecks.

Both backends are held to the same expectations. Gradchecks run on scenes that
keep a margin from every discontinuity of the compositor (see
``_composite_scenes.gradcheck_scene`` and ``margins``): the alpha clamp
o G = 0.999, the skip o G = 1/255, the early stop T (1 - alpha) = 1e-4, the
tile cut (u +- r crossing a multiple of 16 px) and depth crossings.
"""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))  # for `import _composite_scenes`
from _composite_scenes import (brute_force, gradcheck_scene, make_scene, margins,  # noqa: E402
                               random_scene)
from rwref.nn.gradcheck import assert_gradcheck  # noqa: E402
from rwref.splat import composite  # noqa: E402
from rwref.splat.fast import composite_numba  # noqa: E402

BACKENDS = [pytest.param(composite, id="numpy"), pytest.param(composite_numba, id="numba")]
WRT = ["means2d", "conics", "opacities", "colors", "depths"]


def run(backend, scene):
    return backend.composite_forward(**scene)


def at_pixel_centre(n, x, y, opacities, colors, depths, std=1.0, width=20, height=18, bg=None):
    cov = np.tile(np.eye(2) * std ** 2, (n, 1, 1))
    means = np.tile([x + 0.5, y + 0.5], (n, 1))
    bg = np.array([0.25, 0.5, 0.75]) if bg is None else bg
    return make_scene(means, cov, np.asarray(opacities, float), np.asarray(colors, float),
                      np.asarray(depths, float), width, height, bg)


@pytest.mark.parametrize("backend", BACKENDS)
def test_one_gaussian_at_a_pixel_centre(backend):
    o, s, d = 0.7, np.array([1.0, -2.0, 0.5]), 4.0
    scene = at_pixel_centre(1, 5, 4, [o], [s], [d])
    out, cache = run(backend, scene)
    bg = scene["background"]
    assert out.alpha[4, 5] == pytest.approx(o, abs=1e-15)
    np.testing.assert_allclose(out.image[4, 5], o * s + (1 - o) * bg, atol=1e-15)
    assert out.depth[4, 5] == pytest.approx(o * d, abs=1e-15)   # accumulated, not normalised
    # one pixel to the right: G = exp(-1/2) for a unit covariance
    a = o * np.exp(-0.5)
    np.testing.assert_allclose(out.image[4, 6], a * s + (1 - a) * bg, atol=1e-15)
    # pixels the Gaussian does not reach show the background with alpha 0
    np.testing.assert_array_equal(out.image[17, 19], bg)
    assert out.alpha[17, 19] == 0 and out.depth[17, 19] == 0
    assert cache.last_count[4, 5] == 1 and cache.last_count[17, 19] == 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_two_gaussians_follow_depth_order_not_index_order(backend):
    # index 0 is behind (depth 5), index 1 in front (depth 2)
    o0, o1 = 0.6, 0.3
    s0, s1 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    scene = at_pixel_centre(2, 3, 3, [o0, o1], [s0, s1], [5.0, 2.0])
    out, _ = run(backend, scene)
    bg = scene["background"]
    T1, T2 = 1 - o1, (1 - o1) * (1 - o0)
    np.testing.assert_allclose(out.image[3, 3], o1 * s1 + o0 * T1 * s0 + T2 * bg, atol=1e-15)
    assert out.depth[3, 3] == pytest.approx(o1 * 2.0 + o0 * T1 * 5.0, abs=1e-14)   # Eq. 4
    assert out.alpha[3, 3] == pytest.approx(1 - T2, abs=1e-15)


@pytest.mark.parametrize("backend", BACKENDS)
def test_equal_depths_are_composited_in_index_order(backend):
    s0, s1 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    scene = at_pixel_centre(2, 3, 3, [0.5, 0.8], [s0, s1], [2.0, 2.0])
    out, _ = run(backend, scene)
    bg = scene["background"]
    np.testing.assert_allclose(out.image[3, 3], 0.5 * s0 + 0.8 * 0.5 * s1 + 0.1 * bg, atol=1e-15)
    swapped = at_pixel_centre(2, 3, 3, [0.8, 0.5], [s1, s0], [2.0, 2.0])
    out2, _ = run(backend, swapped)
    np.testing.assert_allclose(out2.image[3, 3], 0.8 * s1 + 0.5 * 0.2 * s0 + 0.1 * bg, atol=1e-15)


@pytest.mark.parametrize("backend", BACKENDS)
def test_early_stop_hand_case(backend):
    # T after k layers of alpha = 0.95: 0.05, 2.5e-3, 1.25e-4, then 6.25e-6 <= 1e-4:
    # the loop stops *before* the 4th layer, which is not added.
    cols = np.eye(3)[[0, 1, 2, 0, 1]] * np.arange(1, 6)[:, None]
    scene = at_pixel_centre(5, 2, 2, [0.95] * 5, cols, np.arange(1.0, 6.0))
    out, cache = run(backend, scene)
    T = [1.0, 0.05, 0.05 ** 2, 0.05 ** 3]
    expected = sum(0.95 * T[k] * cols[k] for k in range(3)) + T[3] * scene["background"]
    np.testing.assert_allclose(out.image[2, 2], expected, rtol=1e-13)
    assert cache.T_final[2, 2] == pytest.approx(0.05 ** 3, rel=1e-12)
    assert cache.last_count[2, 2] == 3 and cache.n_visited[2, 2] == 4
    expected_depth = sum(0.95 * T[k] * (k + 1) for k in range(3))
    assert out.depth[2, 2] == pytest.approx(expected_depth, rel=1e-13)


@pytest.mark.parametrize("backend", BACKENDS)
def test_stack_of_099_opacities_matches_brute_force(backend):
    rng = np.random.default_rng(3)
    n = 14
    means = rng.uniform(6, 14, (n, 2))
    cov = np.tile(np.eye(2) * 9.0, (n, 1, 1))
    scene = make_scene(means, cov, np.full(n, 0.99), rng.uniform(-1, 1, (n, 3)),
                       rng.uniform(1, 9, n), 20, 18, np.array([0.1, 0.2, 0.3]))
    oracle = brute_force(scene)
    out, cache = run(backend, scene)
    assert margins(scene, oracle)["n_stopped"] >= 40            # the stop really happens
    for name in ("image", "depth", "alpha"):
        np.testing.assert_allclose(getattr(out, name), oracle[name], rtol=0, atol=1e-14)
    np.testing.assert_array_equal(cache.last_count, oracle["last_count"])
    np.testing.assert_allclose(cache.T_final, oracle["T_final"], rtol=1e-13, atol=0)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("depth_step", [None, 2.0])
def test_random_scene_matches_brute_force(backend, depth_step):
    scene = random_scene(np.random.default_rng(7), 30, 40, 30, channels=4, depth_step=depth_step)
    oracle = brute_force(scene)
    out, cache = run(backend, scene)
    for name in ("image", "depth", "alpha"):
        np.testing.assert_allclose(getattr(out, name), oracle[name], rtol=0, atol=1e-13)
    np.testing.assert_array_equal(cache.last_count, oracle["last_count"])


@pytest.mark.parametrize("backend", BACKENDS)
def test_weights_and_background_sum_to_one(backend):
    # With s_i = 1 and bg = 1, Eq. 5 is sum_i alpha_i T_i + T_final = 1 exactly (telescoping);
    # with d_i = d, Eq. 4 is d (1 - T_final) = d * alpha.
    scene = random_scene(np.random.default_rng(1), 150, 40, 30, channels=2, opacity=(0.3, 0.98),
                         std=(2.0, 8.0))
    scene["colors"] = np.ones_like(scene["colors"])
    scene["background"] = np.ones(2)
    scene["depths"] = np.full_like(scene["depths"], 3.0)
    out, _ = run(backend, scene)
    np.testing.assert_allclose(out.image, 1.0, atol=1e-14)
    np.testing.assert_allclose(out.depth, 3.0 * out.alpha, atol=1e-13)
    assert out.alpha.max() < 1 and out.alpha.min() >= 0
    assert out.alpha.max() > 0.9998          # T_final near 1e-4: pixels stop early


@pytest.mark.parametrize("backend", BACKENDS)
def test_empty_scene_gives_background_and_empty_grads(backend):
    scene = make_scene(np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0), np.zeros((0, 3)),
                       np.zeros(0), 20, 18, np.array([0.0, 0.0, 1.0]))
    scene["conics"] = np.zeros((0, 3))
    out, cache = run(backend, scene)
    np.testing.assert_array_equal(out.image, np.broadcast_to([0.0, 0.0, 1.0], (18, 20, 3)))
    assert not out.depth.any() and not out.alpha.any()
    g = backend.composite_backward(np.ones((18, 20, 3)), np.ones((18, 20)), np.ones((18, 20)),
                                   cache)
    assert g.dmeans2d.shape == (0, 2) and g.dconics.shape == (0, 3) and g.dcolors.shape == (0, 3)


@pytest.mark.parametrize("backend", BACKENDS)
def test_faint_gaussian_has_no_effect_and_no_gradient(backend):
    scene = at_pixel_centre(2, 5, 5, [0.5, 0.003], [[1, 0, 0], [0, 1, 0]], [2.0, 1.0])
    out, cache = run(backend, scene)
    ref = at_pixel_centre(1, 5, 5, [0.5], [[1, 0, 0]], [2.0])
    np.testing.assert_array_equal(out.image, run(backend, ref)[0].image)
    g = backend.composite_backward(np.ones((18, 20, 3)), np.ones((18, 20)), np.ones((18, 20)),
                                   cache)
    assert not g.dmeans2d[1].any() and not g.dopacities[1] and not g.dcolors[1].any()


def test_gradcheck_scene_takes_every_branch_with_margins():
    mg = margins(gradcheck_scene())
    assert mg["n_clamped"] >= 1 and mg["n_stopped"] >= 1 and mg["n_skipped"] >= 100
    assert min(mg["skip"], mg["stop"], mg["depth"]) >= 1e-3 and mg["clamp"] >= 1e-4
    assert mg["tile"] >= 1e-2


def _gradcheck(backend, scene):
    def forward(**kw):
        return backend.composite_forward(**kw)

    def backward(dy, cache):
        return backend.composite_backward(dy.image, dy.depth, dy.alpha, cache)
    assert_gradcheck(forward, backward, scene, wrt=WRT, rng=np.random.default_rng(0))


@pytest.mark.parametrize("seed", [0, 1])
def test_gradcheck_numpy(seed):
    _gradcheck(composite, gradcheck_scene(seed, n=12 + 4 * seed))


@pytest.mark.slow   # pure-Python speed under NUMBA_DISABLE_JIT (it is fast when compiled)
@pytest.mark.parametrize("seed", [0, 1])
def test_gradcheck_numba(seed):
    _gradcheck(composite_numba, gradcheck_scene(seed, n=12 + 4 * seed))


@pytest.mark.parametrize("backend", BACKENDS)
def test_clamped_pixel_passes_no_opacity_gradient(backend):
    # The last Gaussian of gradcheck_scene sits 0.02 px from the centre of pixel (x=5, y=4)
    # with o = 0.9995, so alpha = 0.999 there is constant in o. A cotangent on that pixel
    # alone must give it exactly zero opacity gradient; a backward that forgets the clamp
    # (dalpha/do = G) would not.
    scene = gradcheck_scene(0)
    out, cache = backend.composite_forward(**scene)
    dimage, ddepth, dalpha = (np.zeros_like(out.image), np.zeros_like(out.depth),
                              np.zeros_like(out.alpha))
    dimage[4, 5], ddepth[4, 5], dalpha[4, 5] = 1.0, 1.0, 1.0
    g = backend.composite_backward(dimage, ddepth, dalpha, cache)
    i = scene["opacities"].size - 1
    assert scene["opacities"][i] * np.exp(-0.5 * scene["conics"][i, 0] * 0.02 ** 2) > 0.999
    assert g.dopacities[i] == 0.0 and not g.dmeans2d[i].any() and not g.dconics[i].any()
    assert g.dcolors[i].any()        # it is still composited (with alpha = 0.999)


@pytest.mark.parametrize("backend", BACKENDS)
def test_float32_runs_in_float32(backend):
    scene = random_scene(np.random.default_rng(2), 20, 24, 20, dtype=np.float32)
    out, cache = run(backend, scene)
    assert out.image.dtype == out.depth.dtype == out.alpha.dtype == np.float32
    g = backend.composite_backward(np.ones((20, 24, 3), np.float32), np.ones((20, 24), np.float32),
                                   np.ones((20, 24), np.float32), cache)
    assert all(x.dtype == np.float32 for x in g)


@pytest.mark.parametrize("backend", BACKENDS)
def test_bad_input_is_named(backend):
    scene = random_scene(np.random.default_rng(0), 5, 20, 18)
    for key, value, err, match in [
        ("means2d", np.zeros((4, 2)), ValueError, "opacities|conics"),
        ("conics", np.zeros((5, 2)), ValueError, "conics"),
        ("opacities", np.full(5, 1.5), ValueError, "opacities"),
        ("radii", np.zeros((5, 2)), TypeError, "radii"),
        ("background", np.zeros(4), ValueError, "background"),
        ("colors", np.full((5, 3), np.nan), ValueError, "colors"),
    ]:
        bad = dict(scene, **{key: value})
        with pytest.raises(err, match=match):
            backend.composite_forward(**bad)
    out, cache = backend.composite_forward(**scene)
    with pytest.raises(ValueError, match="dimage"):
        backend.composite_backward(np.zeros((18, 20, 2)), out.depth, out.alpha, cache)
    with pytest.raises(ValueError, match="ddepth"):
        backend.composite_backward(out.image, np.zeros((20, 18)), out.alpha, cache)
    nan_image = np.full_like(out.image, np.nan)
    with pytest.raises(ValueError, match="dimage: non-finite"):
        backend.composite_backward(nan_image, out.depth, out.alpha, cache)
    g = backend.composite_backward(nan_image, out.depth, out.alpha, cache, check_finite=False)
    assert np.isnan(g.dcolors).any()          # unchecked, as asked: the NaN flows through
    with pytest.raises(ValueError, match="ddepth"):   # shapes are checked all the same
        backend.composite_backward(out.image, np.zeros((20, 18)), out.alpha, cache,
                                   check_finite=False)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_one_bad_cotangent_anywhere_is_named(backend, dtype):
    """The Numba backward checks the cotangents inside its kernel, tile by tile: a single
    bad value in any tile (one with Gaussians or none, at the image edge) and in any of
    the three arrays is named with its index; finite values so large that the kernel's
    probe overflows are not an error."""
    scene = random_scene(np.random.default_rng(4), 40, 50, 35, dtype=dtype)
    scene["means2d"][:, 0] *= 0.3            # the right-hand tiles hold no Gaussian
    out, cache = backend.composite_forward(**scene)
    assert cache.bins.tile_offsets[-1] > 0 and np.diff(cache.bins.tile_offsets).min() == 0
    cots = [np.ones_like(out.image), np.ones_like(out.depth), np.ones_like(out.alpha)]
    for which, name in enumerate(("dimage", "ddepth", "dalpha")):
        for at, value in (((0, 0), np.nan), ((34, 49), np.inf), ((17, 40), -np.inf)):
            bad = [c.copy() for c in cots]
            index = at + ((2,) if which == 0 else ())
            bad[which][index] = value
            with pytest.raises(ValueError, match=rf"{name}: non-finite value {value!r} at "
                                                 rf"index \({', '.join(map(str, index))}\)"):
                backend.composite_backward(*bad, cache)
    huge = [c * np.finfo(dtype).max for c in cots]     # finite: the probe overflows
    with np.errstate(over="ignore", invalid="ignore"):  # the gradients overflow, as they may
        got = backend.composite_backward(*huge, cache)
        want = backend.composite_backward(*huge, cache, check_finite=False)
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)


def test_reference_case_is_safe_and_backend_independent():
    from rwref.reference.cases_splat_raster import raster_scene
    from rwref.reference.registry import all_cases
    case = all_cases()["rasterization"]
    arrays = case.run()
    scene = raster_scene(np.random.default_rng(case.seed))
    np.testing.assert_array_equal(arrays["input.means2d"], scene["means2d"])
    mg = margins(scene)      # a cross-checker's rounding must not flip a decision
    assert min(mg["skip"], mg["stop"], mg["depth"]) >= 1e-3 and mg["clamp"] >= 1e-4
    assert mg["tile"] >= 1e-2 and mg["n_clamped"] and mg["n_stopped"] and mg["n_skipped"]
    out, cache = composite_numba.composite_forward(**scene)
    np.testing.assert_allclose(out.image, arrays["output.image"], rtol=0, atol=1e-13)
    np.testing.assert_array_equal(cache.last_count, arrays["intermediate.04.last_count"])
    g = composite_numba.composite_backward(arrays["cotangent.image"], arrays["cotangent.depth"],
                                           arrays["cotangent.alpha"], cache)
    for name in g._fields:               # dmeans2d -> grad.input.means2d
        ref = arrays["grad.input." + name[1:]]
        np.testing.assert_allclose(getattr(g, name), ref, rtol=0,
                                   atol=1e-12 * max(1.0, np.abs(ref).max()))
