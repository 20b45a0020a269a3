"""Tests for rwref.nn.softmax: values, stability, gradchecks over every axis."""

import math

import numpy as np
import pytest

from rwref.nn.gradcheck import assert_gradcheck
from rwref.nn.softmax import (log_softmax_backward, log_softmax_forward, softmax_backward,
                              softmax_forward)


@pytest.mark.parametrize("shape,axis", [((5,), 0), ((3, 4), -1), ((3, 4), 0),
                                        ((2, 3, 5), 1), ((2, 3, 5), -1), ((2, 1, 3), 1)])
@pytest.mark.parametrize("which", ["softmax", "log_softmax"])
def test_gradcheck_every_entry(shape, axis, which, rng):
    fwd, bwd = ((softmax_forward, softmax_backward) if which == "softmax"
                else (log_softmax_forward, log_softmax_backward))
    x = rng.standard_normal(shape) * 2.0
    assert_gradcheck(lambda x: fwd(x, axis=axis), bwd, {"x": x}, rng=rng)


def test_hand_values():
    p, _ = softmax_forward(np.array([0.0, math.log(3.0)]))
    np.testing.assert_allclose(p, [0.25, 0.75], rtol=1e-15)
    l, _ = log_softmax_forward(np.array([0.0, math.log(3.0)]))
    np.testing.assert_allclose(l, [math.log(0.25), math.log(0.75)], rtol=1e-15)


def test_brute_force_matches_along_axis(rng):
    x = rng.standard_normal((3, 4, 5))
    for axis in range(3):
        p, _ = softmax_forward(x, axis=axis)
        e = np.exp(x)
        np.testing.assert_allclose(p, e / e.sum(axis=axis, keepdims=True), rtol=1e-13)
        np.testing.assert_allclose(p.sum(axis=axis), 1.0, rtol=1e-14)
        l, _ = log_softmax_forward(x, axis=axis)
        np.testing.assert_allclose(l, np.log(p), rtol=1e-12, atol=1e-14)


def test_stable_for_large_logits():
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        p, _ = softmax_forward(np.array([1000.0, 1000.0, -1000.0]))
        l, _ = log_softmax_forward(np.array([0.0, -1000.0]))
    np.testing.assert_allclose(p[:2], [0.5, 0.5], rtol=1e-15)
    # log(softmax) would give -inf here; log-softmax is exact.
    np.testing.assert_allclose(l, [0.0, -1000.0], rtol=1e-15, atol=1e-300)


def test_shift_invariance_and_backward_sums_to_zero(rng):
    x = rng.standard_normal((4, 6))
    p1, cache = softmax_forward(x, axis=1)
    p2, _ = softmax_forward(x + 7.5, axis=1)
    np.testing.assert_allclose(p1, p2, rtol=1e-14)
    # Adding a constant along the axis does not change p, so dx sums to 0 there.
    dx = softmax_backward(rng.standard_normal((4, 6)), cache).dx
    np.testing.assert_allclose(dx.sum(axis=1), 0.0, atol=1e-14)


def test_backward_uses_the_full_jacobian(rng):
    # A plausible wrong implementation: dx = dy * p * (1 - p) (the diagonal only).
    x = rng.standard_normal(5)
    dy = rng.standard_normal(5)
    p, cache = softmax_forward(x)
    J = np.diag(p) - np.outer(p, p)
    np.testing.assert_allclose(softmax_backward(dy, cache).dx, J.T @ dy, rtol=1e-13)
    assert not np.allclose(dy * p * (1 - p), J.T @ dy)


def test_bad_inputs():
    with pytest.raises(ValueError, match="axis=2 is out of range"):
        softmax_forward(np.ones((2, 3)), axis=2)
    with pytest.raises(ValueError, match="axis=-3 is out of range"):
        log_softmax_forward(np.ones((2, 3)), axis=-3)
    with pytest.raises(TypeError, match="axis"):
        softmax_forward(np.ones(3), axis=0.5)
    with pytest.raises(ValueError, match="x: non-finite"):
        softmax_forward(np.array([1.0, np.inf]))
    with pytest.raises(ValueError, match="size 0"):
        softmax_forward(np.ones((2, 0)))
    with pytest.raises(TypeError, match="float32 or float64"):
        log_softmax_forward(np.arange(3))
    _, cache = softmax_forward(np.ones((2, 3)))
    with pytest.raises(ValueError, match="dy"):
        softmax_backward(np.ones((3, 2)), cache)
