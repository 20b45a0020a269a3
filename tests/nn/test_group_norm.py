"""Tests for rwref.nn.group_norm: statistics, brute force, gradchecks, bad input."""

import numpy as np
import pytest

from rwref.nn.gradcheck import assert_gradcheck, assert_gradcheck_module
from rwref.nn.group_norm import GroupNorm, group_norm_backward, group_norm_forward
from rwref.nn.layer_norm import layer_norm_forward


def _brute_force(x, gamma, beta, G, eps):
    """Loop over (sample, group); the reading of the definition, no vectorisation."""
    B, C = x.shape[:2]
    y = np.empty_like(x)
    per = C // G
    for b in range(B):
        for g in range(G):
            block = x[b, g * per:(g + 1) * per]
            mu = block.mean()
            var = ((block - mu) ** 2).mean()
            y[b, g * per:(g + 1) * per] = (block - mu) / np.sqrt(var + eps)
    shape = (1, C) + (1,) * (x.ndim - 2)
    return y * gamma.reshape(shape) + beta.reshape(shape)


CASES = [((2, 6, 5, 4), 3), ((3, 4), 2), ((2, 4, 3, 2, 3), 4), ((2, 3, 7), 1), ((3, 6, 1, 3), 6)]


@pytest.mark.parametrize("shape,G", CASES)
def test_gradcheck_every_entry(shape, G, rng):
    x = rng.standard_normal(shape) * 1.5 + 0.3
    C = shape[1]
    inputs = {"x": x, "gamma": rng.standard_normal(C), "beta": rng.standard_normal(C)}
    assert_gradcheck(lambda x, gamma, beta: group_norm_forward(x, gamma, beta, G),
                     group_norm_backward, inputs, rng=rng)


@pytest.mark.parametrize("shape,G", CASES)
def test_matches_brute_force(shape, G, rng):
    x = rng.standard_normal(shape) * 3.0 - 1.0
    C = shape[1]
    gamma, beta = rng.standard_normal(C), rng.standard_normal(C)
    y, _ = group_norm_forward(x, gamma, beta, G, eps=1e-3)
    np.testing.assert_allclose(y, _brute_force(x, gamma, beta, G, 1e-3), rtol=1e-12, atol=1e-13)


def test_zero_mean_unit_variance_per_group(rng):
    B, C, G = 2, 6, 3
    x = rng.standard_normal((B, C, 5, 4)) * 4.0 + 2.0
    y, cache = group_norm_forward(x, np.ones(C), np.zeros(C), G, eps=1e-5)
    yg = y.reshape(B, G, -1)
    np.testing.assert_allclose(yg.mean(axis=-1), 0.0, atol=1e-14)
    var = x.reshape(B, G, -1).var(axis=-1)
    np.testing.assert_allclose(yg.var(axis=-1), var / (var + 1e-5), rtol=1e-13)   # ~1
    np.testing.assert_allclose(cache.xhat, y, rtol=1e-15)
    # A plausible wrong implementation normalises each channel separately (G = C):
    per_channel, _ = group_norm_forward(x, np.ones(C), np.zeros(C), C)
    assert not np.allclose(per_channel, y, atol=1e-3)


def test_one_group_is_layer_norm_over_c_and_spatial(rng):
    x = rng.standard_normal((3, 4, 2, 5))
    y, _ = group_norm_forward(x, np.ones(4), np.zeros(4), 1)
    y_ln, _ = layer_norm_forward(x, np.ones((4, 2, 5)), np.zeros((4, 2, 5)), axes=(-3, -2, -1))
    np.testing.assert_allclose(y, y_ln, rtol=1e-13, atol=1e-14)


def test_constant_group_is_finite():
    # var = 0: eps keeps r finite, xhat = 0, y = beta.
    x = np.full((2, 4, 3), 7.0)
    beta = np.array([1.0, 2.0, 3.0, 4.0])
    y, cache = group_norm_forward(x, np.ones(4), beta, 2)
    np.testing.assert_allclose(y, np.broadcast_to(beta[None, :, None], y.shape), atol=1e-12)
    dx = group_norm_backward(np.ones_like(x), cache).dx
    assert np.all(np.isfinite(dx))


def test_module_gradcheck(rng):
    m = GroupNorm(3, 6).astype(np.float64)
    np.testing.assert_array_equal(m.params["gamma"], 1.0)
    np.testing.assert_array_equal(m.params["beta"], 0.0)
    m.params["gamma"] = rng.standard_normal(6)
    m.params["beta"] = rng.standard_normal(6)
    assert_gradcheck_module(m, {"x": rng.standard_normal((2, 6, 3, 3))}, rng=rng)


def test_float32_stays_float32(rng):
    x = rng.standard_normal((2, 4, 3)).astype(np.float32)
    y, cache = group_norm_forward(x, np.ones(4, np.float32), np.zeros(4, np.float32), 2)
    g = group_norm_backward(np.ones_like(y), cache)
    assert y.dtype == g.dx.dtype == g.dgamma.dtype == np.float32


def test_bad_inputs():
    x = np.ones((2, 6, 3))
    with pytest.raises(ValueError, match="C=6 channels are not divisible by G=4"):
        group_norm_forward(x, np.ones(6), np.zeros(6), 4)
    with pytest.raises(ValueError, match="C=6 channels are not divisible by G=4"):
        GroupNorm(4, 6)
    with pytest.raises(ValueError, match="groups must be a positive int"):
        group_norm_forward(x, np.ones(6), np.zeros(6), 0)
    with pytest.raises(ValueError, match="gamma"):
        group_norm_forward(x, np.ones(5), np.zeros(6), 3)
    with pytest.raises(ValueError, match="beta"):
        group_norm_forward(x, np.ones(6), np.zeros((6, 1)), 3)
    with pytest.raises(ValueError, match=r"x: expected shape \(B, C, \*spatial\)"):
        group_norm_forward(np.ones(6), np.ones(6), np.zeros(6), 3)
    with pytest.raises(ValueError, match="x: non-finite"):
        group_norm_forward(np.full((2, 6), np.nan), np.ones(6), np.zeros(6), 3)
    with pytest.raises(ValueError, match="eps"):
        group_norm_forward(x, np.ones(6), np.zeros(6), 3, eps=0.0)
    _, cache = group_norm_forward(x, np.ones(6), np.zeros(6), 3)
    with pytest.raises(ValueError, match="dy"):
        group_norm_backward(np.ones((2, 6, 4)), cache)
