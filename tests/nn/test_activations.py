"""Tests for rwref.nn.activations: values, gradchecks, stability, bad input."""

import math

import numpy as np
import pytest

from rwref.nn.activations import (gelu_backward, gelu_forward, relu_backward, relu_forward,
                                  sigmoid_backward, sigmoid_forward, silu_backward, silu_forward,
                                  swish_backward, swish_forward)
from rwref.nn.gradcheck import assert_gradcheck

OPS = {
    "relu": (relu_forward, relu_backward),
    "sigmoid": (sigmoid_forward, sigmoid_backward),
    "silu": (silu_forward, silu_backward),
    "gelu": (gelu_forward, gelu_backward),
}


def _away_from_zero(rng, shape, margin=0.05):
    """Normal inputs pushed at least ``margin`` away from ReLU's kink at 0."""
    x = rng.standard_normal(shape) * 2.0
    return np.where(np.abs(x) < margin, np.sign(x + 1e-300) * margin + x, x)


@pytest.mark.parametrize("name", list(OPS))
@pytest.mark.parametrize("shape", [(7,), (2, 3, 5), (3, 1, 4, 2)])
def test_gradcheck_every_entry(name, shape, rng):
    fwd, bwd = OPS[name]
    x = _away_from_zero(rng, shape)
    assert_gradcheck(lambda x: fwd(x), bwd, {"x": x}, rng=rng)


def test_relu_values_and_kink():
    x = np.array([-2.0, -0.0, 0.0, 1e-12, 3.0])
    y, cache = relu_forward(x)
    np.testing.assert_array_equal(y, [0.0, 0.0, 0.0, 1e-12, 3.0])
    dx = relu_backward(np.ones(5), cache).dx
    # The kink at 0 uses the subgradient 0; a tiny positive input passes the gradient.
    np.testing.assert_array_equal(dx, [0.0, 0.0, 0.0, 1.0, 1.0])


def test_sigmoid_silu_values():
    x = np.array([-1.0, 0.0, 2.0])
    s, _ = sigmoid_forward(x)
    np.testing.assert_allclose(s, [1 / (1 + math.e), 0.5, 1 / (1 + math.exp(-2))], rtol=1e-15)
    y, _ = silu_forward(x)
    np.testing.assert_allclose(y, x * s, rtol=1e-15)
    assert swish_forward is silu_forward and swish_backward is silu_backward


def test_sigmoid_silu_stable_at_extremes():
    x = np.array([-1000.0, -50.0, 50.0, 1000.0])
    with np.errstate(over="raise", invalid="raise", divide="raise"):  # naive exp(-x) overflows
        s, cache = sigmoid_forward(x)
        y, scache = silu_forward(x)
        ds = sigmoid_backward(np.ones(4), cache).dx
        dy = silu_backward(np.ones(4), scache).dx
    np.testing.assert_allclose(s, [0.0, math.exp(-50) / (1 + math.exp(-50)), 1 / (1 + math.exp(-50)), 1.0],
                               rtol=1e-14, atol=0)
    assert np.all(np.isfinite(y)) and y[0] == 0.0 and y[-1] == 1000.0
    np.testing.assert_allclose(ds[[0, 3]], 0.0, atol=0)
    np.testing.assert_allclose(dy[[0, 3]], [0.0, 1.0], atol=0)


def test_gelu_is_exact_erf_form_not_tanh():
    # Phi(1) and Phi(-1), standard normal CDF values (from the erf definition).
    x = np.array([-1.0, 0.0, 1.0, 1.5])
    y, cache = gelu_forward(x)
    expected = x * 0.5 * (1 + np.array([math.erf(t / math.sqrt(2)) for t in x]))
    np.testing.assert_allclose(y[[0, 2]], [-0.15865525393145707, 0.8413447460685429], rtol=1e-14)
    np.testing.assert_allclose(y, expected, rtol=1e-15, atol=0)
    # The tanh approximation differs by > 1e-4 at 1.5: a plausible wrong implementation.
    tanh_approx = 0.5 * x * (1 + np.tanh(math.sqrt(2 / math.pi) * (x + 0.044715 * x ** 3)))
    assert abs(tanh_approx[3] - y[3]) > 1e-4
    # Derivative at 0 is Phi(0) = 1/2; at 1 it is Phi(1) + phi(1).
    dx = gelu_backward(np.ones(4), cache).dx
    np.testing.assert_allclose(dx[1], 0.5, rtol=1e-15)
    np.testing.assert_allclose(dx[2], 0.8413447460685429 + math.exp(-0.5) / math.sqrt(2 * math.pi),
                               rtol=1e-14)


@pytest.mark.parametrize("name", list(OPS))
def test_float32_stays_float32(name, rng):
    fwd, bwd = OPS[name]
    x = rng.standard_normal((3, 4)).astype(np.float32)
    y, cache = fwd(x)
    assert y.dtype == np.float32
    assert bwd(np.ones_like(x), cache).dx.dtype == np.float32


@pytest.mark.parametrize("name", list(OPS))
def test_bad_inputs(name):
    fwd, bwd = OPS[name]
    with pytest.raises(ValueError, match="x: non-finite"):
        fwd(np.array([1.0, np.nan]))
    with pytest.raises(TypeError, match="x: expected float32 or float64"):
        fwd(np.array([1, 2]))
    with pytest.raises(TypeError, match="x: expected a numpy array"):
        fwd([1.0, 2.0])
    _, cache = fwd(np.ones(3))
    with pytest.raises(ValueError, match="dy"):
        bwd(np.ones(4), cache)
