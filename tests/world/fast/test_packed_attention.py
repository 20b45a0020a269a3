"""The causal temporal attention on the packed layout (the qkv GEMM's output read in place)
against the reference: split into sequences and heads, rwref.nn.attention with causal=True."""

import numpy as np
import pytest

from rwref.nn.attention import attention_backward, attention_forward, merge_heads, split_heads
from rwref.nn.gradcheck import assert_gradcheck
from rwref.world.fast.temporal_attention_numba import (packed_attention_backward,
                                                       packed_attention_forward)


def _reference(qkv, heads):
    """(B, T, P, 3C) -> out (B, T, P, C), the reference's cache and the split (q, k, v)."""
    B, T, P, C3 = qkv.shape
    C = C3 // 3
    seq = qkv.transpose(0, 2, 1, 3).reshape(B * P, T, C3)
    q, k, v = (split_heads(np.ascontiguousarray(seq[..., i * C:(i + 1) * C]), heads)
               for i in range(3))
    out, cache = attention_forward(q, k, v, causal=True)
    return merge_heads(out).reshape(B, P, T, C).transpose(0, 2, 1, 3), cache


def _reference_backward(dout, cache, heads):
    B, T, P, C = dout.shape
    ds = np.ascontiguousarray(dout.transpose(0, 2, 1, 3)).reshape(B * P, T, C)
    g = attention_backward(split_heads(ds, heads), cache)
    d = np.concatenate([merge_heads(g.dq), merge_heads(g.dk), merge_heads(g.dv)], axis=-1)
    return d.reshape(B, P, T, 3 * C).transpose(0, 2, 1, 3)


@pytest.mark.parametrize("dtype, atol", [(np.float64, 1e-13), (np.float32, 2e-6)])
@pytest.mark.parametrize("shape, heads", [((2, 6, 5, 3 * 32), 2), ((1, 11, 3, 3 * 64), 4),
                                           ((3, 4, 1, 3 * 12), 3)])
def test_parity_with_the_reference(rng, dtype, atol, shape, heads):
    qkv = rng.standard_normal(shape).astype(dtype)
    out, cache = packed_attention_forward(qkv, heads)
    out_ref, cache_ref = _reference(qkv, heads)
    np.testing.assert_allclose(out, out_ref, rtol=0, atol=atol)
    np.testing.assert_allclose(cache.P, cache_ref.P, rtol=0, atol=atol)   # (B P, Hd, T, T)
    dout = rng.standard_normal(out.shape).astype(dtype)
    np.testing.assert_allclose(packed_attention_backward(dout, cache),
                               _reference_backward(dout, cache_ref, heads), rtol=0, atol=5 * atol)


def test_float64_gradcheck_every_entry(rng):
    qkv = rng.standard_normal((2, 4, 3, 3 * 6))
    assert_gradcheck(lambda qkv: packed_attention_forward(qkv, 2),
                     lambda d, c: {"dqkv": packed_attention_backward(d, c)}, {"qkv": qkv}, rng=rng)


def test_frame_a_sees_only_frames_up_to_a(rng):
    # changing frame 3 of one position leaves that position's frames 0..2 and every other
    # position alone; a kernel that mixed positions or looked ahead would fail this
    qkv = rng.standard_normal((1, 6, 4, 3 * 8))
    out, _ = packed_attention_forward(qkv, 2)
    changed = qkv.copy()
    changed[0, 3, 1] += 1.0
    out2, _ = packed_attention_forward(changed, 2)
    np.testing.assert_array_equal(out2[0, :3, 1], out[0, :3, 1])
    np.testing.assert_array_equal(np.delete(out2, 1, axis=2), np.delete(out, 1, axis=2))
    assert not np.allclose(out2[0, 3:, 1], out[0, 3:, 1])


def test_bad_input(rng):
    qkv = rng.standard_normal((2, 3, 2, 3 * 8))
    with pytest.raises(ValueError, match="3 C with C a multiple of heads=3"):
        packed_attention_forward(qkv, 3)
    with pytest.raises(ValueError, match="qkv"):
        packed_attention_forward(qkv[0], 2)
    bad = qkv.copy()
    bad[1, 2, 0, 17] = np.nan
    with pytest.raises(ValueError, match=r"qkv: non-finite.*\(1, 2, 0, 17\)"):
        packed_attention_forward(bad, 2)
    _, cache = packed_attention_forward(qkv, 2)
    with pytest.raises(ValueError, match="dout"):
        packed_attention_backward(np.ones((2, 3, 2, 7)), cache)
