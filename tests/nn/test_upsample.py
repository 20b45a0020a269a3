import numpy as np
import pytest

from rwref.nn.gradcheck import assert_gradcheck, assert_gradcheck_module
from rwref.nn.upsample import (UpsampleNearest, upsample_nearest2d_backward,
                               upsample_nearest2d_forward, upsample_nearest3d_backward,
                               upsample_nearest3d_forward)


def naive_upsample(x, factor):
    """y[..., p] = x[..., p // f] with explicit index loops."""
    n = x.ndim - 2
    f = (factor,) * n if isinstance(factor, int) else tuple(factor)
    y = np.zeros(x.shape[:2] + tuple(S * k for S, k in zip(x.shape[2:], f)))
    for idx in np.ndindex(*y.shape):
        src = idx[:2] + tuple(i // k for i, k in zip(idx[2:], f))
        y[idx] = x[src]
    return y


CONFIGS_2D = [((1, 1, 2, 2), 2), ((2, 3, 3, 5), (2, 3)), ((1, 2, 5, 1), (1, 2)), ((2, 1, 3, 3), 3)]
CONFIGS_3D = [((1, 1, 2, 2, 2), 2), ((2, 2, 3, 1, 2), (2, 1, 3)), ((1, 3, 1, 3, 2), (3, 2, 1))]


def test_hand_computed_2d():
    x = np.array([[[[1.0, 2.0], [3.0, 4.0]]]])
    y, cache = upsample_nearest2d_forward(x, 2)
    assert np.array_equal(y[0, 0], [[1, 1, 2, 2], [1, 1, 2, 2], [3, 3, 4, 4], [3, 3, 4, 4]])
    dy = np.arange(16.0).reshape(1, 1, 4, 4)
    # backward = sum over each 2x2 block
    assert np.array_equal(upsample_nearest2d_backward(dy, cache).dx[0, 0],
                          [[0 + 1 + 4 + 5, 2 + 3 + 6 + 7], [8 + 9 + 12 + 13, 10 + 11 + 14 + 15]])


def test_hand_computed_3d_nonuniform():
    x = np.array([1.0, 2.0]).reshape(1, 1, 2, 1, 1)
    y, cache = upsample_nearest3d_forward(x, (1, 2, 3))
    assert y.shape == (1, 1, 2, 2, 3)
    assert np.all(y[0, 0, 0] == 1.0) and np.all(y[0, 0, 1] == 2.0)
    dx = upsample_nearest3d_backward(np.ones(y.shape), cache).dx
    assert np.array_equal(dx.ravel(), [6.0, 6.0])


@pytest.mark.parametrize("shape,factor", CONFIGS_2D)
def test_2d_matches_naive_and_gradcheck(rng, shape, factor):
    x = rng.standard_normal(shape)
    y, cache = upsample_nearest2d_forward(x, factor)
    assert np.array_equal(y, naive_upsample(x, factor))
    dy = rng.standard_normal(y.shape)
    # adjoint: <up(x), dy> == <x, up^T(dy)>
    assert np.isclose(np.sum(y * dy), np.sum(x * upsample_nearest2d_backward(dy, cache).dx))
    assert_gradcheck(lambda x: upsample_nearest2d_forward(x, factor), upsample_nearest2d_backward,
                     dict(x=x))


@pytest.mark.parametrize("shape,factor", CONFIGS_3D)
def test_3d_matches_naive_and_gradcheck(rng, shape, factor):
    x = rng.standard_normal(shape)
    y, cache = upsample_nearest3d_forward(x, factor)
    assert np.array_equal(y, naive_upsample(x, factor))
    assert_gradcheck(lambda x: upsample_nearest3d_forward(x, factor), upsample_nearest3d_backward,
                     dict(x=x))


def test_module_gradcheck(rng):
    assert_gradcheck_module(UpsampleNearest((2, 1), 2), dict(x=rng.standard_normal((2, 2, 2, 3))))
    assert_gradcheck_module(UpsampleNearest(2, 3), dict(x=rng.standard_normal((1, 2, 2, 1, 2))))
    assert UpsampleNearest(2).params == {}


def test_float32_and_no_aliasing(rng):
    x = rng.standard_normal((1, 2, 3, 3)).astype(np.float32)
    y, cache = upsample_nearest2d_forward(x, 2)
    assert y.dtype == np.float32
    assert upsample_nearest2d_backward(np.ones_like(y), cache).dx.dtype == np.float32
    y1, _ = upsample_nearest2d_forward(x, 1)     # factor 1 must still return a fresh array
    assert np.array_equal(y1, x) and not np.shares_memory(y1, x)
    y1[0, 0, 0, 0] = 7.0


def test_bad_inputs():
    with pytest.raises(ValueError, match=r"x: expected 4 dims"):
        upsample_nearest2d_forward(np.zeros((2, 3, 3)), 2)
    with pytest.raises(ValueError, match=r"x: expected 5 dims"):
        upsample_nearest3d_forward(np.zeros((1, 2, 3, 3)), 2)
    with pytest.raises(ValueError, match=r"factor: every entry must be >= 1"):
        upsample_nearest2d_forward(np.zeros((1, 1, 2, 2)), 0)
    with pytest.raises(TypeError, match=r"factor: expected an int or 2 ints"):
        upsample_nearest2d_forward(np.zeros((1, 1, 2, 2)), 1.5)
    bad = np.zeros((1, 1, 2, 2))
    bad[0, 0, 1, 0] = np.inf
    with pytest.raises(ValueError, match=r"x: non-finite value inf at index \(0, 0, 1, 0\)"):
        upsample_nearest2d_forward(bad, 2)
    _, cache = upsample_nearest2d_forward(np.zeros((1, 1, 2, 2)), 2)
    with pytest.raises(ValueError, match=r"dy: axis 3 has size 3, expected 4"):
        upsample_nearest2d_backward(np.zeros((1, 1, 4, 3)), cache)
    with pytest.raises(ValueError, match=r"spatial_dims must be 2 or 3"):
        UpsampleNearest(2, 1)
