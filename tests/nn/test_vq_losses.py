"""Tests for rwref.nn.vq_losses (codebook and commitment terms, Eq. 15-16)."""

import numpy as np
import pytest

from rwref.nn.gradcheck import assert_gradcheck
from rwref.nn.vq_losses import (codebook_loss_backward, codebook_loss_forward,
                                commitment_loss_backward, commitment_loss_forward)


def test_hand_value_and_reduction_is_mean_over_all_entries():
    z_e = np.array([[1.0, 2.0], [0.0, 0.0], [3.0, -1.0]])      # M = 3, D = 2
    codes = np.array([[1.0, 0.0], [0.0, 1.0], [3.0, -1.0]])
    for fwd in (codebook_loss_forward, commitment_loss_forward):
        loss, _ = fwd(z_e, codes)
        assert loss == pytest.approx((4.0 + 1.0) / 6, abs=1e-15)   # / (M D), not / M


def test_gradients_go_only_where_the_stop_gradient_allows(rng):
    z_e = rng.standard_normal((4, 3))
    codes = rng.standard_normal((4, 3))
    _, c1 = codebook_loss_forward(z_e, codes)
    g1 = codebook_loss_backward(2.0, c1)
    assert g1._fields == ("dcodes",)                              # no dz_e: sg[z_e]
    assert np.allclose(g1.dcodes, 2.0 * 2 * (codes - z_e) / 12, atol=1e-15)
    _, c2 = commitment_loss_forward(z_e, codes)
    g2 = commitment_loss_backward(2.0, c2)
    assert g2._fields == ("dz_e",)                                # no dcodes: sg[codes]
    assert np.allclose(g2.dz_e, 2.0 * 2 * (z_e - codes) / 12, atol=1e-15)


def test_gradcheck_codebook_loss_wrt_codes(rng):
    inputs = {"z_e": rng.standard_normal((2, 3, 4)), "codes": rng.standard_normal((2, 3, 4))}
    assert_gradcheck(codebook_loss_forward, codebook_loss_backward, inputs, wrt=["codes"], rng=rng)


def test_gradcheck_commitment_loss_wrt_z_e(rng):
    inputs = {"z_e": rng.standard_normal((2, 3, 4)), "codes": rng.standard_normal((2, 3, 4))}
    assert_gradcheck(commitment_loss_forward, commitment_loss_backward, inputs, wrt=["z_e"], rng=rng)


def test_bad_inputs_raise(rng):
    with pytest.raises(ValueError, match="codes"):
        codebook_loss_forward(rng.standard_normal((3, 4)), rng.standard_normal((3, 5)))
    with pytest.raises(ValueError, match="z_e: expected shape"):
        commitment_loss_forward(np.array(1.0), np.array(1.0))
