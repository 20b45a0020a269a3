"""Tests for rwref.nn.layer_norm: trailing-axes statistics, gradchecks, bad input."""

import numpy as np
import pytest

from rwref.nn.gradcheck import assert_gradcheck, assert_gradcheck_module
from rwref.nn.layer_norm import LayerNorm, layer_norm_backward, layer_norm_forward

CASES = [((3, 5), (-1,)), ((2, 3, 4), (-1,)), ((2, 3, 4), (-2, -1)), ((2, 3, 2, 3), (1, 2, 3)),
         ((7,), (0,)), ((3, 1, 5), (-1, -2))]


@pytest.mark.parametrize("shape,axes", CASES)
def test_gradcheck_every_entry(shape, axes, rng):
    k = len(axes)
    norm_shape = shape[-k:]
    inputs = {"x": rng.standard_normal(shape) * 2.0 + 0.5,
              "gamma": rng.standard_normal(norm_shape), "beta": rng.standard_normal(norm_shape)}
    assert_gradcheck(lambda x, gamma, beta: layer_norm_forward(x, gamma, beta, axes),
                     layer_norm_backward, inputs, rng=rng)


def test_matches_brute_force(rng):
    x = rng.standard_normal((3, 4, 5)) * 3.0
    gamma, beta = rng.standard_normal((4, 5)), rng.standard_normal((4, 5))
    y, _ = layer_norm_forward(x, gamma, beta, axes=(-2, -1), eps=1e-4)
    for b in range(3):
        mu, var = x[b].mean(), x[b].var()
        np.testing.assert_allclose(y[b], (x[b] - mu) / np.sqrt(var + 1e-4) * gamma + beta,
                                   rtol=1e-12, atol=1e-13)


def test_zero_mean_unit_variance(rng):
    x = rng.standard_normal((4, 8)) * 5.0 - 3.0
    y, _ = layer_norm_forward(x, np.ones(8), np.zeros(8))
    np.testing.assert_allclose(y.mean(axis=-1), 0.0, atol=1e-14)
    var = x.var(axis=-1)
    np.testing.assert_allclose(y.var(axis=-1), var / (var + 1e-5), rtol=1e-13)
    # Normalising over the wrong axis (the batch) is a plausible mistake:
    y_wrong = (x - x.mean(0)) / np.sqrt(x.var(0) + 1e-5)
    assert not np.allclose(y, y_wrong, atol=1e-3)


def test_module_gradcheck(rng):
    m = LayerNorm((3, 4)).astype(np.float64)
    assert m.axes == (-2, -1)
    np.testing.assert_array_equal(m.params["gamma"], np.ones((3, 4)))
    m.params["gamma"] = rng.standard_normal((3, 4))
    m.params["beta"] = rng.standard_normal((3, 4))
    assert_gradcheck_module(m, {"x": rng.standard_normal((2, 3, 4))}, rng=rng)
    m1 = LayerNorm(5).astype(np.float64)
    m1.params["gamma"] = rng.standard_normal(5)
    assert_gradcheck_module(m1, {"x": rng.standard_normal((2, 3, 5))}, rng=rng)


def test_float32_stays_float32(rng):
    x = rng.standard_normal((2, 6)).astype(np.float32)
    m = LayerNorm(6)
    y, cache = m.forward(x)
    dinputs, grads = m.backward(np.ones_like(y), cache)
    assert y.dtype == dinputs["dx"].dtype == grads["gamma"].dtype == np.float32


def test_bad_inputs():
    x = np.ones((2, 3, 4))
    with pytest.raises(ValueError, match="must be distinct trailing axes"):
        layer_norm_forward(x, np.ones(3), np.zeros(3), axes=(1,))
    with pytest.raises(ValueError, match="must be distinct trailing axes"):
        layer_norm_forward(x, np.ones(4), np.zeros(4), axes=(-1, -1))
    with pytest.raises(ValueError, match="axis 3 is invalid"):
        layer_norm_forward(x, np.ones(4), np.zeros(4), axes=(3,))
    with pytest.raises(ValueError, match="at least one axis"):
        layer_norm_forward(x, np.ones(4), np.zeros(4), axes=())
    with pytest.raises(ValueError, match="gamma"):
        layer_norm_forward(x, np.ones(3), np.zeros(4))
    with pytest.raises(ValueError, match="beta"):
        layer_norm_forward(x, np.ones((3, 4)), np.zeros(4), axes=(-2, -1))
    with pytest.raises(ValueError, match="x: non-finite"):
        layer_norm_forward(np.full((2, 4), np.inf), np.ones(4), np.zeros(4))
    with pytest.raises(ValueError, match="eps"):
        layer_norm_forward(x, np.ones(4), np.zeros(4), eps=-1.0)
    with pytest.raises(ValueError, match="normalized_shape"):
        LayerNorm(0)
    _, cache = layer_norm_forward(x, np.ones(4), np.zeros(4))
    with pytest.raises(ValueError, match="dy"):
        layer_norm_backward(np.ones((2, 3)), cache)
