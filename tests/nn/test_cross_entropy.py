"""Tests for rwref.nn.cross_entropy (Eq. 14/19/20 softmax loss)."""

import math

import numpy as np
import pytest

from rwref.nn.cross_entropy import (cross_entropy_backward, cross_entropy_forward,
                                    cross_entropy_nd_backward, cross_entropy_nd_forward,
                                    flatten_class_axis, unflatten_class_axis)
from rwref.nn.gradcheck import assert_gradcheck


def _ce(ignore_index=None, class_weights=None):
    def forward(logits, targets):
        return cross_entropy_forward(logits, targets, ignore_index, class_weights)
    return forward


def test_hand_computed_value():
    # Two entries, C = 3. Entry 0: logits (0, 0, 0) -> p = 1/3 each, nll = log 3.
    # Entry 1: logits (log 1, log 2, log 1) -> p = (1/4, 1/2, 1/4), target 1 -> nll = log 2.
    logits = np.array([[0.0, 0.0, 0.0], [0.0, math.log(2.0), 0.0]])
    targets = np.array([2, 1])
    loss, _ = cross_entropy_forward(logits, targets)
    assert loss == pytest.approx((math.log(3.0) + math.log(2.0)) / 2, abs=1e-15)
    # Weighted (PyTorch convention: divide by the sum of the weights of the kept entries).
    w = np.array([1.0, 3.0, 2.0])
    loss_w, _ = cross_entropy_forward(logits, targets, class_weights=w)
    assert loss_w == pytest.approx((2 * math.log(3.0) + 3 * math.log(2.0)) / 5, abs=1e-15)


def test_ignore_index_is_a_mean_over_kept_entries(rng):
    logits = rng.standard_normal((6, 4))
    targets = np.array([0, 3, -100, 1, -100, 2])
    loss, _ = cross_entropy_forward(logits, targets, ignore_index=-100)
    keep = targets != -100
    ref, _ = cross_entropy_forward(logits[keep], targets[keep])
    assert loss == pytest.approx(ref, abs=1e-14)
    # A plausible wrong implementation divides by N instead of the kept count.
    assert abs(loss - ref * keep.sum() / len(targets)) > 1e-3


def test_weights_normalise_by_total_weight_not_count(rng):
    logits = rng.standard_normal((5, 3))
    targets = np.array([0, 1, 2, 2, 7])          # 7 = ignored
    w = np.array([0.5, 2.0, 1.5])
    loss, _ = cross_entropy_forward(logits, targets, ignore_index=7, class_weights=w)
    logp = logits - np.log(np.exp(logits).sum(1, keepdims=True))
    nll = -logp[np.arange(4), targets[:4]]
    wt = w[targets[:4]]
    assert loss == pytest.approx(np.sum(wt * nll) / np.sum(wt), abs=1e-14)
    assert abs(loss - np.sum(wt * nll) / 4) > 1e-3


def test_all_ignored_gives_zero_loss_and_zero_gradient(rng):
    logits = rng.standard_normal((4, 3))
    loss, cache = cross_entropy_forward(logits, np.full(4, 255), ignore_index=255)
    g = cross_entropy_backward(1.0, cache)
    assert loss == 0.0 and np.all(g.dlogits == 0.0) and np.all(np.isfinite(g.dlogits))
    # Kept entries whose class weight is 0 are the same situation.
    loss, cache = cross_entropy_forward(logits, np.zeros(4, int), class_weights=np.array([0.0, 1, 1]))
    assert loss == 0.0 and np.all(cross_entropy_backward(1.0, cache).dlogits == 0.0)


def test_large_logits_do_not_overflow():
    logits = np.array([[1000.0, 0.0], [-1000.0, 1000.0]])
    loss, cache = cross_entropy_forward(logits, np.array([1, 1]))
    assert loss == pytest.approx(500.0, abs=1e-9)   # entry 0: nll 1000; entry 1: ~0
    assert np.all(np.isfinite(cross_entropy_backward(1.0, cache).dlogits))


@pytest.mark.parametrize("ignore_index,weights", [(None, None), (4, None), (4, "w"), (None, "w")])
def test_gradcheck(rng, ignore_index, weights):
    logits = rng.standard_normal((7, 5))
    targets = np.array([0, 4, 1, 4, 3, 2, 1])
    w = rng.uniform(0.2, 2.0, 5) if weights else None
    assert_gradcheck(_ce(ignore_index, w), cross_entropy_backward,
                     {"logits": logits, "targets": targets}, rng=rng)


def test_class_axis_helpers_round_trip(rng):
    x = rng.standard_normal((2, 3, 4, 5))             # (B, C, H, W)
    labels = rng.integers(0, 3, (2, 4, 5))
    x2, l1 = flatten_class_axis(x, labels)
    assert x2.shape == (40, 3) and l1.shape == (40,)
    # Row n is entry (b, h, w) in C order, with its C class scores.
    assert np.array_equal(x2[1 * 20 + 2 * 5 + 3], x[1, :, 2, 3]) and l1[33] == labels[1, 2, 3]
    assert np.array_equal(unflatten_class_axis(x2, x.shape), x)
    with pytest.raises(ValueError, match="labels must have shape"):
        flatten_class_axis(x, labels[:, :3])


def test_nd_wrapper_matches_flat_and_gradchecks(rng):
    logits = rng.standard_normal((2, 4, 3, 2))        # (B, C, X, Y)
    targets = rng.integers(0, 4, (2, 3, 2))
    targets[0, 1, 1] = -1
    loss, _ = cross_entropy_nd_forward(logits, targets, ignore_index=-1)
    flat = np.moveaxis(logits, 1, -1).reshape(-1, 4)
    ref, _ = cross_entropy_forward(flat, targets.reshape(-1), ignore_index=-1)
    assert loss == pytest.approx(ref, abs=1e-15)
    assert_gradcheck(lambda logits, targets: cross_entropy_nd_forward(logits, targets, -1),
                     cross_entropy_nd_backward, {"logits": logits, "targets": targets}, rng=rng)


def test_bad_inputs_raise_with_names(rng):
    logits = rng.standard_normal((3, 4))
    with pytest.raises(ValueError, match="targets: label 4 is outside"):
        cross_entropy_forward(logits, np.array([0, 1, 4]))
    with pytest.raises(TypeError, match="targets: expected integer"):
        cross_entropy_forward(logits, np.array([0.0, 1.0, 2.0]))
    with pytest.raises(ValueError, match="targets"):
        cross_entropy_forward(logits, np.array([0, 1]))
    with pytest.raises(ValueError, match="class_weights"):
        cross_entropy_forward(logits, np.array([0, 1, 2]), class_weights=np.ones(3))
    with pytest.raises(ValueError, match="class_weights: weights must be >= 0"):
        cross_entropy_forward(logits, np.array([0, 1, 2]), class_weights=-np.ones(4))
    bad = logits.copy()
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="logits: non-finite"):
        cross_entropy_forward(bad, np.array([0, 1, 2]))


def test_reference_case_agrees_with_direct_formula():
    from rwref.reference.registry import all_cases
    a = all_cases()["cross_entropy"].run()
    z, t, w = a["input.logits"], a["input.targets"].astype(int), a["input.class_weights"]
    keep = t != int(a["input.ignore_index"])
    assert (~keep).sum() == 2 and z.shape == (10, 5)
    nll = np.log(np.exp(z[keep]).sum(1)) - z[keep, t[keep]]
    assert float(a["output.loss"]) == pytest.approx(np.sum(w[t[keep]] * nll) / np.sum(w[t[keep]]),
                                                    abs=1e-14)
