"""Tests for rwref.nn.regression (the L2 of Eq. 20 in both readings, and smooth-L1)."""

import numpy as np
import pytest

from rwref.nn.gradcheck import assert_gradcheck
from rwref.nn.regression import (l2_distance_backward, l2_distance_forward, mse_backward,
                                 mse_forward, smooth_l1_backward, smooth_l1_forward)


def test_mse_and_distance_hand_values():
    pred = np.array([[3.0, 4.0], [1.0, 1.0]])
    target = np.array([[0.0, 0.0], [1.0, 1.0]])
    mse, _ = mse_forward(pred, target)
    assert mse == pytest.approx((9 + 16) / 4, abs=1e-15)
    dist, _ = l2_distance_forward(pred, target)
    assert dist == pytest.approx(5.0 / 2, abs=1e-15)       # mean over the 2 waypoints
    # The two readings differ: sqrt(mse * D) is not the mean distance.
    assert abs(dist - np.sqrt(mse * 2)) > 0.5


def test_distance_subgradient_is_zero_where_points_coincide():
    pred = np.array([[1.0, 2.0], [0.0, 0.0]])
    target = np.array([[1.0, 2.0], [3.0, 4.0]])
    _, cache = l2_distance_forward(pred, target)
    g = l2_distance_backward(1.0, cache)
    assert np.all(g.dpred[0] == 0.0) and np.all(np.isfinite(g.dpred))
    assert np.allclose(g.dpred[1], np.array([-0.6, -0.8]) / 2, atol=1e-15)


def test_smooth_l1_hand_values_and_beta_zero_is_l1():
    pred = np.array([0.5, -3.0, 1.0])
    target = np.zeros(3)
    loss, _ = smooth_l1_forward(pred, target, beta=1.0)
    # 0.5 * 0.25 / 1;  3 - 0.5;  |x| = beta is on the linear branch: 1 - 0.5 (equal to the
    # quadratic branch's 0.5 * 1 / 1 there: the value is continuous at the kink).
    assert loss == pytest.approx((0.125 + 2.5 + 0.5) / 3, abs=1e-15)
    l1, _ = smooth_l1_forward(pred, target, beta=0.0)
    assert l1 == pytest.approx((0.5 + 3.0 + 1.0) / 3, abs=1e-15)
    _, cache = smooth_l1_forward(np.array([0.0, 2.0]), np.zeros(2), beta=0.0)
    assert np.array_equal(smooth_l1_backward(1.0, cache).dpred, np.array([0.0, 0.5]))


def test_smooth_l1_is_c1_at_the_kink():
    beta = 0.7
    below, _ = smooth_l1_forward(np.array([beta - 1e-9]), np.zeros(1), beta)
    above, _ = smooth_l1_forward(np.array([beta + 1e-9]), np.zeros(1), beta)
    assert abs(above - below) < 3e-9
    _, cb = smooth_l1_forward(np.array([beta - 1e-12]), np.zeros(1), beta)
    _, ca = smooth_l1_forward(np.array([beta]), np.zeros(1), beta)
    assert smooth_l1_backward(1.0, cb).dpred[0] == pytest.approx(smooth_l1_backward(1.0, ca).dpred[0])


def test_gradcheck_mse(rng):
    inputs = {"pred": rng.standard_normal((3, 4)), "target": rng.standard_normal((3, 4))}
    assert_gradcheck(mse_forward, mse_backward, inputs, rng=rng)


def test_gradcheck_l2_distance(rng):
    inputs = {"pred": rng.standard_normal((2, 6, 2)), "target": rng.standard_normal((2, 6, 2))}
    assert_gradcheck(l2_distance_forward, l2_distance_backward, inputs, rng=rng)


def test_gradcheck_smooth_l1_away_from_kink(rng):
    beta = 0.5
    x = rng.uniform(-2.0, 2.0, (5, 4))
    x[np.abs(np.abs(x) - beta) < 1e-2] += 0.05               # keep a margin from |x| = beta
    target = rng.standard_normal((5, 4))
    inputs = {"pred": target + x, "target": target}
    fwd = lambda pred, target: smooth_l1_forward(pred, target, beta)   # noqa: E731
    assert_gradcheck(fwd, smooth_l1_backward, inputs, rng=rng)
    assert np.any(np.abs(x) < beta) and np.any(np.abs(x) > beta)      # both branches checked


def test_bad_inputs_raise(rng):
    a = rng.standard_normal((2, 3))
    with pytest.raises(ValueError, match="target"):
        mse_forward(a, a[:, :2])
    with pytest.raises(ValueError, match="beta"):
        smooth_l1_forward(a, a, beta=-1.0)
    with pytest.raises(ValueError, match="pred: expected at least 1 dims"):
        l2_distance_forward(np.array(1.0), np.array(2.0))
    with pytest.raises(ValueError, match="dloss"):
        mse_backward(np.ones(2), mse_forward(a, a)[1])
