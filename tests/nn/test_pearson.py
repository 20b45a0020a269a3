"""Tests for rwref.nn.pearson (the depth loss of Eq. 6: 1 - Pearson r)."""

import math

import numpy as np
import pytest

from rwref.nn.gradcheck import assert_gradcheck
from rwref.nn.pearson import pearson_depth_loss_backward, pearson_depth_loss_forward


def _forward(pred, target, valid):
    return pearson_depth_loss_forward(pred, target, valid)


def _grad(pred, target, valid):
    _, cache = pearson_depth_loss_forward(pred, target, valid)
    return pearson_depth_loss_backward(1.0, cache).dpred


def test_hand_computed_value():
    # pred (1, 2, 3), target (1, 2, 4): cov = 1, var_p = 2/3, var_t = 14/9, r = sqrt(27/28)
    # without eps; with eps inside the roots r = 1 / sqrt((2/3 + eps)(14/9 + eps)).
    pred = np.array([[1.0, 2.0, 3.0]])
    target = np.array([[1.0, 2.0, 4.0]])
    valid = np.ones((1, 3), bool)
    loss, _ = pearson_depth_loss_forward(pred, target, valid)
    eps = 1e-8
    assert loss == pytest.approx(1.0 - 1.0 / math.sqrt((2 / 3 + eps) * (14 / 9 + eps)), abs=1e-15)
    assert abs(loss - (1.0 - math.sqrt(27.0 / 28.0))) < 2e-8      # the eps bias is ~eps / var
    loss, _ = pearson_depth_loss_forward(pred, target, valid, eps=1e-2)
    assert loss == pytest.approx(1.0 - 1.0 / math.sqrt((2 / 3 + 1e-2) * (14 / 9 + 1e-2)), abs=1e-15)


def test_positive_affine_change_gives_zero(rng):
    target = rng.uniform(2.0, 40.0, (2, 6, 7))
    valid = rng.random((2, 6, 7)) < 0.7
    pred = 0.37 * target + 5.0
    loss, cache = pearson_depth_loss_forward(pred, target, valid)
    assert abs(loss) < 1e-6
    assert np.max(np.abs(pearson_depth_loss_backward(1.0, cache).dpred)) < 1e-6   # a minimum


def test_negative_affine_change_gives_two(rng):
    target = rng.uniform(2.0, 40.0, (6, 7))
    valid = rng.random((6, 7)) < 0.7
    loss, _ = pearson_depth_loss_forward(-2.5 * target + 100.0, target, valid)
    assert abs(loss - 2.0) < 1e-6


def test_independent_noise_gives_about_one(rng):
    pred = rng.standard_normal((2, 64, 64))
    target = rng.uniform(1.0, 50.0, (2, 64, 64))
    loss, _ = pearson_depth_loss_forward(pred, target, np.ones((2, 64, 64), bool))
    # |r| of independent samples is ~ 1/sqrt(n) = 1/64; 4 standard deviations:
    assert abs(loss - 1.0) < 4.0 / 64.0


def test_constant_images_give_one_and_finite_gradient(rng):
    target = rng.uniform(1.0, 10.0, (2, 3, 4))
    valid = np.ones((2, 3, 4), bool)
    pred = np.full((2, 3, 4), 7.0)                          # constant rendered depth
    loss, cache = pearson_depth_loss_forward(pred, target, valid)
    assert loss == 1.0
    assert np.all(np.isfinite(pearson_depth_loss_backward(1.0, cache).dpred))
    loss, cache = pearson_depth_loss_forward(target, np.full_like(target, 3.0), valid)
    assert loss == 1.0                                     # constant target (e.g. a wall)
    assert np.all(pearson_depth_loss_backward(1.0, cache).dpred == 0.0)   # nothing to correlate with


def test_fewer_than_two_valid_pixels(rng):
    pred = rng.standard_normal((3, 4, 4))
    target = rng.uniform(1.0, 10.0, (3, 4, 4))
    valid = np.zeros((3, 4, 4), bool)
    valid[0, 1, 2] = True                                   # one pixel: no correlation
    loss, cache = pearson_depth_loss_forward(pred, target, valid)
    assert loss == 0.0 and np.all(pearson_depth_loss_backward(1.0, cache).dpred == 0.0)
    # Images without a correlation are left out of the batch mean, not counted as 0.
    valid[2] = True
    loss, _ = pearson_depth_loss_forward(pred, target, valid)
    alone, _ = pearson_depth_loss_forward(pred[2], target[2], valid[2])
    assert loss == pytest.approx(alone, abs=1e-15)


def test_batch_is_mean_of_images_and_2d_input(rng):
    pred = rng.standard_normal((2, 5, 4))
    target = rng.uniform(1.0, 10.0, (2, 5, 4))
    valid = rng.random((2, 5, 4)) < 0.8
    loss, _ = pearson_depth_loss_forward(pred, target, valid)
    per = [pearson_depth_loss_forward(pred[b], target[b], valid[b])[0] for b in range(2)]
    assert loss == pytest.approx(np.mean(per), abs=1e-15)
    assert _grad(pred[0], target[0], valid[0]).shape == (5, 4)


def test_invalid_pixels_are_never_read(rng):
    pred = rng.standard_normal((2, 4, 5))
    target = rng.uniform(1.0, 10.0, (2, 4, 5))
    valid = rng.random((2, 4, 5)) < 0.6
    loss, _ = pearson_depth_loss_forward(pred, target, valid)
    pred2, target2 = pred.copy(), target.copy()
    pred2[~valid] = 1e6
    target2[~valid] = np.nan                                 # e.g. "no LiDAR return"
    loss2, cache2 = pearson_depth_loss_forward(pred2, target2, valid)
    assert loss2 == pytest.approx(loss, abs=1e-14)
    d = pearson_depth_loss_backward(1.0, cache2).dpred
    assert np.all(d[~valid] == 0.0) and np.all(np.isfinite(d))


def test_gradcheck_all_entries_with_mask(rng):
    pred = rng.uniform(1.0, 5.0, (2, 4, 5))
    target = 0.5 * pred + rng.standard_normal((2, 4, 5))    # correlated, not perfectly
    valid = rng.random((2, 4, 5)) < 0.7
    assert_gradcheck(_forward, pearson_depth_loss_backward,
                     {"pred": pred, "target": target, "valid": valid}, wrt=["pred"], rng=rng)


def test_gradient_invariances(rng):
    # 1 - r is invariant to pred -> pred + b, so the gradient sums to 0 over the valid pixels;
    # forgetting to centre pred (a plausible bug) breaks this.
    pred = rng.standard_normal((4, 6))
    target = rng.uniform(1.0, 10.0, (4, 6))
    valid = rng.random((4, 6)) < 0.8
    d = _grad(pred, target, valid)
    assert abs(d[valid].sum()) < 1e-14
    # ... and (up to eps) to pred -> a pred, a > 0: the gradient is orthogonal to centred pred.
    a = pred[valid] - pred[valid].mean()
    assert abs(np.dot(d[valid], a)) < 1e-7


def test_bad_inputs_raise(rng):
    x = rng.standard_normal((3, 4))
    with pytest.raises(TypeError, match="valid: expected a bool mask"):
        pearson_depth_loss_forward(x, x, np.ones((3, 4)))
    with pytest.raises(ValueError, match="target"):
        pearson_depth_loss_forward(x, x[:, :3], np.ones((3, 4), bool))
    with pytest.raises(ValueError, match="pred: expected shape"):
        pearson_depth_loss_forward(x[0], x[0], np.ones(4, bool))
    bad = x.copy()
    bad[1, 1] = np.nan
    with pytest.raises(ValueError, match="target \\(at valid pixels\\)"):
        pearson_depth_loss_forward(x, bad, np.ones((3, 4), bool))
    with pytest.raises(ValueError, match="eps"):
        pearson_depth_loss_forward(x, x, np.ones((3, 4), bool), eps=0.0)


def test_matches_numpy_corrcoef_and_reference_case(rng):
    pred = rng.standard_normal((3, 5, 6))
    target = pred + rng.standard_normal((3, 5, 6))
    valid = rng.random((3, 5, 6)) < 0.6
    loss, _ = pearson_depth_loss_forward(pred, target, valid)
    ref = np.mean([1 - np.corrcoef(pred[b][valid[b]], target[b][valid[b]])[0, 1] for b in range(3)])
    assert loss == pytest.approx(ref, abs=1e-7)            # differs only by the eps bias
    from rwref.reference.registry import all_cases
    a = all_cases()["pearson_loss"].run()
    v = a["input.valid"].astype(bool)
    ref = np.mean([1 - np.corrcoef(a["input.pred"][b][v[b]], a["input.target"][b][v[b]])[0, 1]
                   for b in range(2)])
    assert float(a["output.loss"]) == pytest.approx(ref, abs=1e-7)
