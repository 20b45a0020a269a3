import numpy as np
import pytest

from rwref.amvae.grouped_vq import (frozen_from_cache, grouped_vq_backward, grouped_vq_forward,
                                    merge_groups, split_groups)
from rwref.nn.gradcheck import assert_gradcheck


def _setup(rng, G=2, D=3, K=5):
    s = rng.standard_normal((2, G * D, 2, 3))
    books = {"a": rng.standard_normal((K, D)), "b": rng.standard_normal((K, D))}
    return s, books


def test_split_merge_layout(rng):
    s = rng.standard_normal((1, 6, 2, 2))
    v = split_groups(s, 2)
    assert v.shape == (1, 2, 2, 2, 3)
    assert np.array_equal(v[0, 1, 1, 0], s[0, 3:6, 1, 0])     # group 1 = channels 3..5
    assert np.array_equal(merge_groups(v), s)


def test_forward_picks_nearest_code_per_group(rng):
    s, books = _setup(rng)
    (q, idx, loss), cache = grouped_vq_forward(s, books, ("a", "b"), beta=0.5)
    v = split_groups(s, 2)
    for g, name in enumerate("ab"):
        d2 = ((v[:, g, ..., None, :] - books[name]) ** 2).sum(-1)
        assert np.array_equal(idx[:, g], d2.argmin(-1))
        assert np.array_equal(split_groups(q, 2)[:, g], books[name][idx[:, g]])
    # L = sum_g (L_cb + beta L_com) and both terms equal mean ||v - q||^2 in value
    per_group = [np.mean((v[:, g] - books[n][idx[:, g]]) ** 2) for g, n in enumerate("ab")]
    assert loss == pytest.approx(1.5 * sum(per_group))


def test_straight_through_spec(rng):
    """ds = dq (identity) + beta dL * 2 (v - q) / (M D); codebooks only from the codebook term."""
    s, books = _setup(rng)
    beta, dL = 0.5, 1.7
    (q, idx, _), cache = grouped_vq_forward(s, books, ("a", "b"), beta)
    dq = rng.standard_normal(q.shape)
    g = grouped_vq_backward(dq, dL, cache)
    M_D = s.shape[0] * s.shape[2] * s.shape[3] * 3
    np.testing.assert_allclose(g.ds, dq + beta * dL * 2 * (s - q) / M_D, rtol=1e-12)
    # With no loss cotangent the encoder receives the decoder's gradient unchanged.
    g0 = grouped_vq_backward(dq, 0.0, cache)
    np.testing.assert_array_equal(g0.ds, dq)
    assert not g0.dcodebooks["a"].any() and not g0.dcodebooks["b"].any()


def test_shared_codebook_collects_both_groups(rng):
    s, books = _setup(rng)
    (_, _, _), c_sep = grouped_vq_forward(s, {"a": books["a"], "b": books["a"].copy()}, ("a", "b"), 1.0)
    (_, _, _), c_shared = grouped_vq_forward(s, {"a": books["a"]}, ("a", "a"), 1.0)
    dq = rng.standard_normal(s.shape)
    sep = grouped_vq_backward(dq, 1.0, c_sep).dcodebooks
    shared = grouped_vq_backward(dq, 1.0, c_shared).dcodebooks
    assert set(shared) == {"a"}
    np.testing.assert_allclose(shared["a"], sep["a"] + sep["b"], rtol=1e-12)


def test_surrogate_matches_forward_and_gradchecks(rng):
    """The frozen surrogate has the real forward's value and the STE as its exact derivative."""
    s, books = _setup(rng)
    (q, idx, loss), cache = grouped_vq_forward(s, books, ("a", "b"), 0.7)
    frozen = frozen_from_cache(cache)
    (q2, idx2, loss2), _ = grouped_vq_forward(s, books, ("a", "b"), 0.7, frozen)
    np.testing.assert_allclose(q2, q, rtol=1e-15, atol=1e-15)
    assert np.array_equal(idx2, idx) and loss2 == pytest.approx(loss, rel=1e-14)

    def forward(s, a, b):
        (q, _, loss), c = grouped_vq_forward(s, {"a": a, "b": b}, ("a", "b"), 0.7, frozen)
        return (q, np.array(loss)), c

    def backward(dy, c):
        g = grouped_vq_backward(dy[0], float(dy[1]), c)
        return {"ds": g.ds, "da": g.dcodebooks["a"], "db": g.dcodebooks["b"]}

    assert_gradcheck(forward, backward, {"s": s, "a": books["a"], "b": books["b"]})


def test_real_forward_is_not_the_ste(rng):
    """A finite difference of the *real* forward sees no decoder path to s (argmin is flat):
    this is why the gradcheck uses the surrogate, and why a 'true gradient' would be wrong."""
    s, books = _setup(rng)
    (q, _, _), _ = grouped_vq_forward(s, books, ("a", "b"), 0.7)
    s2 = s.copy()
    s2[0, 0, 0, 0] += 1e-6
    (q2, _, _), _ = grouped_vq_forward(s2, books, ("a", "b"), 0.7)
    assert np.array_equal(q, q2)        # d q / d s = 0 almost everywhere


def test_bad_input(rng):
    s, books = _setup(rng)
    with pytest.raises(KeyError, match="no codebook named 'c'"):
        grouped_vq_forward(s, books, ("a", "c"), 1.0)
    with pytest.raises(ValueError, match="not divisible"):
        grouped_vq_forward(s[:, :5], books, ("a", "b"), 1.0)
