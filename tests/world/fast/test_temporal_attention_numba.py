import numpy as np
import pytest

from rwref.nn.gradcheck import assert_gradcheck
from rwref.world.fast.temporal_attention_numba import (temporal_attention_backward,
                                                       temporal_attention_forward)
from rwref.world.temporal_attention import (temporal_attention_backward_numpy,
                                            temporal_attention_forward_numpy)


def _qkv(rng, shape, dtype=np.float64):
    return tuple(rng.standard_normal(shape).astype(dtype) for _ in range(3))


# d = 16 is the world model's head size (one vector per row); 8, 24, 32 and 40
# exercise the 8-lane chunk, two 16-lane chunks and the scalar tail.
@pytest.mark.parametrize("shape", [(1, 1, 1, 3), (3, 2, 5, 4), (7, 3, 11, 8), (16, 2, 15, 16),
                                   (4, 2, 15, 24), (5, 1, 6, 32), (3, 2, 20, 40)])
@pytest.mark.parametrize("dtype,tol", [(np.float64, 1e-12), (np.float32, 1e-5)])
def test_parity_with_numpy_twin(rng, shape, dtype, tol):
    q, k, v = _qkv(rng, shape, dtype)
    out, cache = temporal_attention_forward(q, k, v)
    ref, ref_cache = temporal_attention_forward_numpy(q, k, v)
    assert out.dtype == dtype
    np.testing.assert_allclose(out, ref, rtol=tol, atol=tol)
    np.testing.assert_allclose(cache.P, ref_cache.P, rtol=tol, atol=tol)
    dout = rng.standard_normal(shape).astype(dtype)
    g = temporal_attention_backward(dout, cache)
    r = temporal_attention_backward_numpy(dout, ref_cache)
    for a, b in zip(g, r):
        np.testing.assert_allclose(a, b, rtol=tol * 10, atol=tol * 10)


def test_first_frame_sees_only_itself_and_future_is_masked(rng):
    q, k, v = _qkv(rng, (2, 2, 4, 3))
    out, cache = temporal_attention_forward(q, k, v)
    np.testing.assert_allclose(out[:, :, 0], v[:, :, 0], atol=1e-12)
    assert np.all(np.triu(np.ones((4, 4)), 1)[None, None] * cache.P == 0)
    # changing a future frame's key/value must not change earlier outputs
    v2 = v.copy(); v2[:, :, 3] += 10
    k2 = k.copy(); k2[:, :, 3] -= 3
    out2, _ = temporal_attention_forward(q, k2, v2)
    np.testing.assert_allclose(out2[:, :, :3], out[:, :, :3], atol=1e-12)


def test_gradcheck_numba_kernel(rng):
    q, k, v = _qkv(rng, (2, 2, 5, 3))
    assert_gradcheck(temporal_attention_forward, temporal_attention_backward, dict(q=q, k=k, v=v))


def test_bad_input(rng):
    q, k, v = _qkv(rng, (2, 2, 5, 3))
    with pytest.raises(ValueError, match="k: axis 2"):
        temporal_attention_forward(q, k[:, :, :4], v)
    q[0, 0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="q: non-finite"):
        temporal_attention_forward(q, k, v)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("name", ["q", "k", "v"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_is_named_by_the_fused_check(rng, dtype, name, bad):
    # The Numba forward checks finiteness inside its kernel; -inf in a key or
    # inf in a value must be caught too, although softmax could hide some of them.
    arrays = dict(zip("qkv", _qkv(rng, (3, 2, 5, 16), dtype)))
    arrays[name][2, 1, 4, 15] = bad
    with pytest.raises(ValueError, match=rf"{name}: non-finite.*\(2, 1, 4, 15\)"):
        temporal_attention_forward(arrays["q"], arrays["k"], arrays["v"])
