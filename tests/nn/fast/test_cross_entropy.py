"""rwref.nn.fast.cross_entropy against its reference twin rwref.nn.cross_entropy."""

import numpy as np
import pytest

from rwref.nn import cross_entropy as reference
from rwref.nn.fast import cross_entropy as fast
from rwref.nn.gradcheck import assert_gradcheck


def _case(rng, N=37, C=6, dtype=np.float64):
    logits = (rng.standard_normal((N, C)) * 3.0).astype(dtype)
    targets = rng.integers(0, C, N)
    return logits, targets


def test_float64_gradcheck_every_entry_with_weights_and_ignored(rng):
    logits, targets = _case(rng, 9, 4)
    targets[[1, 5]] = -1
    weights = np.array([0.5, 2.0, 1.0, 0.0])

    def forward(logits):
        return fast.cross_entropy_forward(logits, targets, -1, weights)

    def backward(dloss, cache):
        return fast.cross_entropy_backward(dloss, cache)
    assert_gradcheck(forward, backward, {"logits": logits}, rng=rng)


@pytest.mark.parametrize("dtype, atol", [(np.float64, 1e-13), (np.float32, 2e-6)])
@pytest.mark.parametrize("C", [18, 128])
def test_parity_with_the_reference(rng, dtype, atol, C):
    # 700 rows: several parallel chunks of 256 and a ragged one; 18 and 128 classes are
    # the tokenizer's and the world model's
    logits, targets = _case(rng, 700, C, dtype)
    targets[::7] = 255
    loss_ref, c_ref = reference.cross_entropy_forward(logits, targets, 255)
    loss, c = fast.cross_entropy_forward(logits, targets, 255)
    assert loss.dtype == dtype
    np.testing.assert_allclose(loss, loss_ref, rtol=10 * atol)
    np.testing.assert_allclose(c.p, c_ref.p, rtol=0, atol=atol)
    np.testing.assert_array_equal(c.w_norm, c_ref.w_norm)
    d, d_ref = fast.cross_entropy_backward(1.5, c).dlogits, reference.cross_entropy_backward(1.5, c_ref).dlogits
    np.testing.assert_allclose(d, d_ref, rtol=0, atol=atol)
    assert np.all(d[::7] == 0)                     # ignored rows get no gradient


def test_hand_computed_loss():
    # two classes, logits (0, log 3): p = (1/4, 3/4); target 1 -> nll = log(4/3)
    loss, c = fast.cross_entropy_forward(np.array([[0.0, np.log(3.0)]]), np.array([1]))
    np.testing.assert_allclose(loss, np.log(4.0 / 3.0), rtol=1e-15)
    np.testing.assert_allclose(fast.cross_entropy_backward(1.0, c).dlogits, [[0.25, -0.25]],
                               rtol=1e-14)


def test_large_logits_do_not_overflow_and_all_ignored_is_zero():
    logits = np.array([[1000.0, -1000.0, 0.0]], np.float32)
    loss, _ = fast.cross_entropy_forward(logits, np.array([0]))
    assert np.isfinite(loss) and abs(float(loss)) < 1e-6
    loss, c = fast.cross_entropy_forward(logits, np.array([7]), ignore_index=7)
    assert float(loss) == 0.0 and np.all(fast.cross_entropy_backward(1.0, c).dlogits == 0)


def test_bad_input(rng):
    logits, targets = _case(rng, 5, 3)
    with pytest.raises(ValueError, match="targets: label 3"):
        fast.cross_entropy_forward(logits, np.array([0, 1, 2, 3, 0]))
    bad = logits.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="logits: non-finite"):
        fast.cross_entropy_forward(bad, targets)
    with pytest.raises(TypeError, match="float32 or float64"):
        fast.cross_entropy_forward(logits.astype(np.float16), targets)
