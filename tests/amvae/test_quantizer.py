import numpy as np
import pytest

from rwref.amvae.quantizer import (codebook_usage, nearest_codes, quantize_backward,
                                   quantize_forward, restart_dead_codes)


def test_nearest_code_matches_brute_force(rng):
    z = rng.standard_normal((50, 4))
    cb = rng.standard_normal((7, 4))
    brute = np.argmin(((z[:, None, :] - cb[None]) ** 2).sum(-1), axis=1)
    (zq, idx), _ = quantize_forward(z, cb)
    assert np.array_equal(idx, brute)
    assert np.array_equal(zq, cb[brute])


def test_hand_case_and_tie_breaks_low():
    cb = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 3.0]])
    z = np.array([[0.9, 0.1], [1.1, 0.0], [1.0, 0.0], [0.1, 2.0]])
    assert nearest_codes(z, cb).tolist() == [0, 1, 0, 2]   # (1, 0) is a tie: lower index


def test_straight_through_is_identity_on_z_and_zero_on_codebook(rng):
    """The STE is a definition: dz = dz_q, no codebook gradient from this path."""
    z = rng.standard_normal((5, 3))
    cb = rng.standard_normal((4, 3))
    _, cache = quantize_forward(z, cb)
    dzq = rng.standard_normal((5, 3))
    g = quantize_backward(dzq, cache)
    assert np.array_equal(g.dz, dzq) and g.dz is not dzq
    assert g.dcodebook.shape == cb.shape and not g.dcodebook.any()


def test_usage_statistics():
    u = codebook_usage(np.array([0, 0, 1, 1]), 4)
    assert u.counts.tolist() == [2, 2, 0, 0] and u.dead == 2
    assert u.perplexity == pytest.approx(2.0)
    assert codebook_usage(np.arange(8), 8).perplexity == pytest.approx(8.0)


def test_dead_code_restart(rng):
    cb = np.zeros((3, 2))
    z = np.ones((4, 2)) * 5
    n = restart_dead_codes(cb, np.array([1, 0, 0]), z, rng)
    assert n == 2 and (cb[1:] == 5).all() and (cb[0] == 0).all()


def test_bad_input():
    with pytest.raises(ValueError, match="z: axis 1 .*D"):
        nearest_codes(np.zeros((3, 5)), np.zeros((4, 4)))
    with pytest.raises(ValueError, match="non-finite"):
        nearest_codes(np.full((3, 4), np.nan), np.zeros((4, 4)))
