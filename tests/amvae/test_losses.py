import numpy as np
import pytest

from rwref.amvae.losses import lovasz_margin, recon_loss_backward, recon_loss_forward
from rwref.nn.cross_entropy import cross_entropy_forward
from rwref.nn.gradcheck import assert_gradcheck
from rwref.nn.lovasz import lovasz_softmax_forward


def _softmax(z):
    e = np.exp(z - z.max(1, keepdims=True))
    return e / e.sum(1, keepdims=True)


def test_value_is_ce_plus_lambda_lovasz(rng):
    logits = rng.standard_normal((30, 6))
    target = rng.integers(0, 4, 30)                  # classes 4, 5 absent
    (loss, ce, lov), _ = recon_loss_forward(logits, target, 0.5)
    want_ce = float(cross_entropy_forward(logits, target)[0])
    want_lov = float(lovasz_softmax_forward(_softmax(logits), target)[0])   # all 6 columns
    assert ce == pytest.approx(want_ce) and lov == pytest.approx(want_lov, rel=1e-12)
    assert loss == pytest.approx(want_ce + 0.5 * want_lov)


def test_gradcheck_away_from_kinks():
    rng = np.random.default_rng(0)               # a seed whose input is far from every kink
    logits = 2 * rng.standard_normal((12, 4))
    target = rng.integers(0, 3, 12)
    assert lovasz_margin(logits, target) > 1e-3     # declared margin from the Lovász kinks

    def forward(logits):
        (loss, _, _), c = recon_loss_forward(logits, target, 0.8)
        return np.array(loss), c

    assert_gradcheck(forward, lambda d, c: {"dlogits": recon_loss_backward(float(d), c).dlogits},
                     {"logits": logits})


def test_lambda_zero_is_plain_cross_entropy(rng):
    logits = rng.standard_normal((8, 3))
    target = rng.integers(0, 3, 8)
    (loss, ce, lov), c = recon_loss_forward(logits, target, 0.0)
    assert lov == 0.0 and loss == ce


def test_bad_target():
    with pytest.raises(ValueError, match="target: label 7"):
        recon_loss_forward(np.zeros((2, 3)), np.array([0, 7]), 1.0)
