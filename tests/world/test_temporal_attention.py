import numpy as np
import pytest

from rwref.nn.gradcheck import assert_gradcheck
from rwref.world.temporal_attention import (temporal_attention_backward,
                                            temporal_attention_backward_numpy,
                                            temporal_attention_forward,
                                            temporal_attention_forward_numpy)


def _qkv(rng, shape, dtype=np.float64):
    return tuple(rng.standard_normal(shape).astype(dtype) for _ in range(3))


@pytest.mark.parametrize("shape", [(1, 1, 1, 3), (3, 2, 5, 4), (7, 3, 11, 8), (16, 2, 15, 16)])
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
