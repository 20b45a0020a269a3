"""What only the Numba compositor has: ``out=`` buffers, ``check_attributes=False`` and
a cache that also holds the composited pairs (and still feeds the reference backward)."""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(__file__)))  # tests/splat: _composite_scenes
from _composite_scenes import random_scene  # noqa: E402
from rwref.splat import composite  # noqa: E402
from rwref.splat.fast import composite_numba  # noqa: E402


def test_out_buffers_receive_the_images_and_bad_ones_are_refused():
    """``out=`` (render() passes slices of its (V, H, W, ...) outputs) gets exactly the
    images the call would return, and a wrong shape, dtype or layout is named."""
    scene = random_scene(np.random.default_rng(3), 30, 24, 20)
    want, _ = composite_numba.composite_forward(**scene)
    stack = np.full((2, 20, 24, 3), np.nan)
    depth, alpha = np.full((2, 20, 24), np.nan), np.full((2, 20, 24), np.nan)
    out = composite.CompositeOutputs(stack[1], depth[1], alpha[1])
    got, cache = composite_numba.composite_forward(**scene, out=out)
    assert np.shares_memory(got.image, stack) and np.shares_memory(got.alpha, alpha)
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)
    assert np.isnan(stack[0]).all() and np.isnan(depth[0]).all()      # the rest untouched
    composite_numba.composite_backward(*[np.ones_like(x) for x in want], cache)
    for bad, match in [
        (out._replace(image=np.zeros((20, 24, 2))), r"out.image: expected a float64 array"),
        (out._replace(depth=np.zeros((20, 24), np.float32)), "out.depth"),
        (out._replace(alpha=np.zeros((20, 48))[:, ::2]), "out.alpha: expected a writeable"),
    ]:
        with pytest.raises(ValueError, match=match):
            composite_numba.composite_forward(**scene, out=bad)
    with pytest.raises(TypeError, match="out: expected CompositeOutputs"):
        composite_numba.composite_forward(**scene, out=(stack[1], depth[1], alpha[1]))


def test_unchecked_attributes_keep_their_shape_checks():
    """``check_attributes=False`` (render() has checked the scene once) skips the value
    checks of opacities and colors only: the same images for good values, and every
    shape and the projected arrays are still checked."""
    scene = random_scene(np.random.default_rng(5), 30, 24, 20)
    want, _ = composite_numba.composite_forward(**scene)
    got, _ = composite_numba.composite_forward(**scene, check_attributes=False)
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="opacities"):
        composite_numba.composite_forward(**dict(scene, opacities=np.full(30, 1.5)))
    out, _ = composite_numba.composite_forward(**dict(scene, opacities=np.full(30, 1.5),
                                                      colors=np.full((30, 3), np.nan)),
                                               check_attributes=False)     # not refused
    assert np.isnan(out.image).any()
    for key, value, match in [("opacities", np.full(29, 0.5), "opacities"),
                              ("colors", np.zeros((30, 2, 1)), "colors"),
                              ("means2d", np.full((30, 2), np.nan), "means2d: non-finite")]:
        with pytest.raises(ValueError, match=match):
            composite_numba.composite_forward(**dict(scene, **{key: value}),
                                              check_attributes=False)


def test_the_numba_cache_is_a_composite_cache_plus_the_pairs():
    assert composite_numba.CompositeNumbaCache._fields == (
        composite.CompositeCache._fields + ("pairs",))
    scene = random_scene(np.random.default_rng(6), 40, 24, 20)
    _, c_nb = composite_numba.composite_forward(**scene)
    _, c_ref = composite.composite_forward(**scene)
    cot = [np.random.default_rng(7).standard_normal(x.shape)
           for x in (np.zeros((20, 24, 3)), np.zeros((20, 24)), np.zeros((20, 24)))]
    for a, b in zip(composite.composite_backward(*cot, c_nb),
                    composite.composite_backward(*cot, c_ref)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * max(1.0, np.abs(b).max()))
