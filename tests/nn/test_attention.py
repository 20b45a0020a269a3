"""Tests for rwref.nn.attention: SDPA values, masks, gradchecks, multi-head module."""

import math

import numpy as np
import pytest

from rwref.nn.attention import (MultiHeadAttention, attention_backward, attention_forward,
                                merge_heads, split_heads)
from rwref.nn.gradcheck import assert_gradcheck, assert_gradcheck_module


def _qkv(rng, B, Hd, Tq, Tk, d):
    return (rng.standard_normal((B, Hd, Tq, d)), rng.standard_normal((B, Hd, Tk, d)),
            rng.standard_normal((B, Hd, Tk, d)))


def _brute_force(q, k, v, allowed):
    """Loop over (b, head, query); allowed[b, h, i, j] bool."""
    B, Hd, Tq, d = q.shape
    out = np.zeros_like(q)
    P = np.zeros((B, Hd, Tq, k.shape[2]))
    for b in range(B):
        for h in range(Hd):
            for i in range(Tq):
                js = [j for j in range(k.shape[2]) if allowed[b, h, i, j]]
                s = np.array([q[b, h, i] @ k[b, h, j] / math.sqrt(d) for j in js])
                w = np.exp(s - s.max())
                w /= w.sum()
                P[b, h, i, js] = w
                out[b, h, i] = sum(wj * v[b, h, j] for wj, j in zip(w, js))
    return out, P


def _random_mask(rng, shape):
    """A random bool mask whose every query row keeps at least one key."""
    m = rng.random(shape) < 0.6
    m[..., 0] |= ~m.any(axis=-1)
    return m


GRAD_CASES = [  # (B, Hd, Tq, Tk, d, causal, mask shape or None)
    (2, 1, 3, 3, 2, True, None),
    (2, 3, 4, 5, 3, False, None),
    (3, 2, 4, 4, 5, False, (3, 2, 4, 4)),
    (2, 2, 5, 5, 1, True, (2, 1, 1, 5)),     # causal + key-padding mask (broadcast)
    (1, 1, 1, 4, 3, False, None),
]


@pytest.mark.parametrize("B,Hd,Tq,Tk,d,causal,mask_shape", GRAD_CASES)
def test_gradcheck_every_entry(B, Hd, Tq, Tk, d, causal, mask_shape, rng):
    q, k, v = _qkv(rng, B, Hd, Tq, Tk, d)
    mask = None
    if mask_shape is not None:
        mask = _random_mask(rng, mask_shape)
        mask[..., 0] = True                    # key 0 keeps every causal row non-empty
    assert_gradcheck(lambda q, k, v: attention_forward(q, k, v, causal=causal, mask=mask),
                     attention_backward, {"q": q, "k": k, "v": v}, rng=rng)


@pytest.mark.parametrize("causal", [False, True])
def test_matches_brute_force(causal, rng):
    B, Hd, T, d = 2, 3, 5, 4
    q, k, v = _qkv(rng, B, Hd, T, T, d)
    mask = _random_mask(rng, (B, Hd, T, T))
    mask[..., 0] = True
    out, cache = attention_forward(q, k, v, causal=causal, mask=mask)
    allowed = mask & (np.tri(T, dtype=bool) if causal else True)
    ref_out, ref_P = _brute_force(q, k, v, allowed)
    np.testing.assert_allclose(out, ref_out, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(cache.P, ref_P, rtol=1e-12, atol=1e-14)


def test_causal_row0_attends_only_to_itself(rng):
    q, k, v = _qkv(rng, 2, 2, 5, 5, 4)
    out, cache = attention_forward(q, k, v, causal=True)
    np.testing.assert_array_equal(cache.P[..., 0, :], np.eye(5)[0].reshape(1, 1, 5).repeat(2, 0)
                                  .repeat(2, 1))
    np.testing.assert_allclose(out[..., 0, :], v[..., 0, :], rtol=1e-15)
    # The whole strict upper triangle (j > i) is exactly 0, and rows sum to 1.
    assert np.all(cache.P[..., np.triu_indices(5, 1)[0], np.triu_indices(5, 1)[1]] == 0.0)
    np.testing.assert_allclose(cache.P.sum(-1), 1.0, rtol=1e-14)


def test_causal_output_ignores_the_future(rng):
    q, k, v = _qkv(rng, 1, 2, 4, 4, 3)
    out, _ = attention_forward(q, k, v, causal=True)
    k2, v2 = k.copy(), v.copy()
    k2[:, :, 2:] += 5.0
    v2[:, :, 2:] -= 3.0
    out2, _ = attention_forward(q, k2, v2, causal=True)
    np.testing.assert_array_equal(out[:, :, :2], out2[:, :, :2])
    assert not np.allclose(out[:, :, 2:], out2[:, :, 2:])


def test_zero_query_averages_values(rng):
    _, k, v = _qkv(rng, 2, 1, 3, 4, 2)
    out, cache = attention_forward(np.zeros((2, 1, 3, 2)), k, v)
    np.testing.assert_allclose(cache.P, 0.25, rtol=1e-15)
    np.testing.assert_allclose(out, np.broadcast_to(v.mean(axis=2, keepdims=True), out.shape),
                               rtol=1e-14)


def test_scale_is_one_over_sqrt_d(rng):
    # With one query and two keys, logit difference = (q.k0 - q.k1) / sqrt(d).
    d = 9
    q = np.ones((1, 1, 1, d))
    k = np.zeros((1, 1, 2, d))
    k[..., 0, :] = 1.0
    _, cache = attention_forward(q, k, np.zeros((1, 1, 2, d)))
    p0 = 1 / (1 + math.exp(-d / math.sqrt(d)))     # softmax of [3, 0]
    np.testing.assert_allclose(cache.P[0, 0, 0], [p0, 1 - p0], rtol=1e-14)


def test_masked_keys_get_no_gradient(rng):
    q, k, v = _qkv(rng, 2, 2, 3, 4, 3)
    mask = np.ones((1, 1, 1, 4), bool)
    mask[..., 2] = False                      # key 2 hidden from every query
    out, cache = attention_forward(q, k, v, mask=mask)
    g = attention_backward(rng.standard_normal(out.shape), cache)
    np.testing.assert_array_equal(g.dk[:, :, 2], 0.0)
    np.testing.assert_array_equal(g.dv[:, :, 2], 0.0)
    assert np.all(cache.P[..., 2] == 0.0)


def test_float32_stays_float32(rng):
    q, k, v = (a.astype(np.float32) for a in _qkv(rng, 2, 2, 3, 3, 4))
    out, cache = attention_forward(q, k, v, causal=True)
    g = attention_backward(np.ones_like(out), cache)
    assert out.dtype == cache.P.dtype == g.dq.dtype == g.dk.dtype == g.dv.dtype == np.float32


def test_bad_inputs(rng):
    q, k, v = _qkv(rng, 2, 2, 3, 4, 5)
    with pytest.raises(ValueError, match="causal=True needs Tq == Tk"):
        attention_forward(q, k, v, causal=True)
    with pytest.raises(ValueError, match="k: axis 3 \\(d\\)"):
        attention_forward(q, k[..., :4], v)
    with pytest.raises(ValueError, match="v: axis 2 \\(Tk\\)"):
        attention_forward(q, k, v[:, :, :3])
    with pytest.raises(ValueError, match="q: expected 4 dims"):
        attention_forward(q[0], k, v)
    with pytest.raises(TypeError, match="mask: expected dtype bool"):
        attention_forward(q, k, v, mask=np.ones((3, 4)))
    with pytest.raises(ValueError, match="mask: shape \\(3, 5\\) does not broadcast"):
        attention_forward(q, k, v, mask=np.ones((3, 5), bool))
    empty = np.ones((3, 4), bool)
    empty[1] = False
    with pytest.raises(ValueError, match="query .* has no allowed key"):
        attention_forward(q, k, v, mask=empty)
    bad = q.copy()
    bad[1, 0, 2, 3] = np.nan
    with pytest.raises(ValueError, match="q: non-finite"):
        attention_forward(bad, k, v)
    _, cache = attention_forward(q, k, v)
    with pytest.raises(ValueError, match="dout"):
        attention_backward(np.ones((2, 2, 4, 5)), cache)


# ---------------------------------------------------------------- multi-head attention

def _mha(rng, C, heads, bias=True, causal=False):
    m = MultiHeadAttention(rng, C, heads, bias=bias, causal=causal).astype(np.float64)
    for name in list(m.params):
        if name.startswith("b"):
            m.params[name] = rng.standard_normal(C) * 0.5   # non-zero biases get checked too
    return m


def test_split_merge_heads_roundtrip(rng):
    x = rng.standard_normal((2, 3, 6))
    h = split_heads(x, 2)
    assert h.shape == (2, 2, 3, 3)
    np.testing.assert_array_equal(h[1, 1, 2], x[1, 2, 3:6])    # channel c = h d + j
    np.testing.assert_array_equal(merge_heads(h), x)


@pytest.mark.parametrize("causal", [False, True])
def test_mha_gradcheck_self_attention(causal, rng):
    m = _mha(rng, 6, 2, causal=causal)
    assert_gradcheck_module(m, {"x": rng.standard_normal((2, 3, 6))}, rng=rng)


def test_mha_gradcheck_cross_attention_with_mask(rng):
    m = _mha(rng, 4, 2)
    mask = np.array([[True, False, True], [False, True, True]])    # (Tq, Tk)
    inputs = {"x": rng.standard_normal((2, 2, 4)), "context": rng.standard_normal((2, 3, 4)),
              "mask": mask}
    assert_gradcheck_module(m, inputs, rng=rng)


def test_mha_gradcheck_no_bias(rng):
    m = _mha(rng, 3, 1, bias=False)
    assert sorted(m.params) == ["Wk", "Wo", "Wq", "Wv"]
    assert_gradcheck_module(m, {"x": rng.standard_normal((3, 2, 3))}, rng=rng)


def test_mha_matches_per_head_brute_force(rng):
    C, heads, T = 6, 3, 4
    m = _mha(rng, C, heads, causal=True)
    x = rng.standard_normal((2, T, C))
    y, _ = m.forward(x)
    p = m.params
    d = C // heads
    q, k, v = (x @ p["W" + n].T + p["b" + n] for n in "qkv")
    o = np.zeros_like(x)
    for b in range(2):
        for h in range(heads):
            sl = slice(h * d, (h + 1) * d)
            s = q[b, :, sl] @ k[b, :, sl].T / math.sqrt(d)
            s = np.where(np.tri(T, dtype=bool), s, -np.inf)
            w = np.exp(s - s.max(axis=1, keepdims=True))
            o[b, :, sl] = (w / w.sum(axis=1, keepdims=True)) @ v[b, :, sl]
    np.testing.assert_allclose(y, o @ p["Wo"].T + p["bo"], rtol=1e-12, atol=1e-13)


def test_mha_causal_output_ignores_future_frames(rng):
    m = _mha(rng, 4, 2, causal=True)
    x = rng.standard_normal((1, 5, 4))
    y, _ = m.forward(x)
    x2 = x.copy()
    x2[:, 3:] += 1.0
    y2, _ = m.forward(x2)
    np.testing.assert_array_equal(y[:, :3], y2[:, :3])


def test_mha_bad_inputs(rng):
    with pytest.raises(ValueError, match="C=6 must be a positive multiple of heads=4"):
        MultiHeadAttention(rng, 6, 4)
    m = MultiHeadAttention(rng, 4, 2)
    with pytest.raises(ValueError, match="x: axis 2 has size 5"):
        m.forward(np.ones((1, 3, 5), np.float32))
    with pytest.raises(ValueError, match="context: axis 0 \\(B\\)"):
        m.forward(np.ones((1, 3, 4), np.float32), context=np.ones((2, 3, 4), np.float32))
