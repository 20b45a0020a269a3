"""rwref.img2occ.fast.stereo_cost_numba against its reference twin rwref.img2occ.stereo_cost."""

import numpy as np
import pytest

from rwref.img2occ import stereo_cost as reference
from rwref.img2occ.fast import stereo_cost_numba as fast
from rwref.nn.gradcheck import assert_gradcheck

from _rigid import rigid as _rigid


def _case(rng, V, C, H, W, D, dtype=np.float64, motion=0.4):
    """Random features and a rig whose motions leave some samples outside or behind."""
    feat_cur = rng.standard_normal((V, C, H, W)).astype(dtype)
    feat_prev = rng.standard_normal((V, C, H, W)).astype(dtype)
    K = np.tile(np.array([[0.9 * W, 0.0, 0.5 * W + 0.1], [0.0, 0.9 * W, 0.5 * H - 0.2],
                          [0.0, 0.0, 1.0]]), (V, 1, 1))
    T = np.stack([_rigid(rng.normal(0, 0.05, 3), rng.normal(0, motion, 3)) for _ in range(V)])
    depths = np.linspace(0.8, 12.0, D)
    return feat_cur, feat_prev, K, T, depths


# float64: the two differ only in summation order. float32: the reference rounds the
# warped samples to float32 and sums the C products in float32, the twin sums in float64;
# a few float32 ulps of the largest entry cover both.
@pytest.mark.parametrize("dtype, tol", [(np.float64, 1e-12), (np.float32, 1e-5)])
@pytest.mark.parametrize("V, C, H, W, D", [(2, 3, 5, 7, 4), (3, 16, 6, 11, 9), (1, 2, 1, 6, 3),
                                           (2, 5, 4, 1, 2)])
def test_parity_with_the_reference(rng, dtype, tol, V, C, H, W, D):
    inputs = _case(rng, V, C, H, W, D, dtype)
    (c_ref, v_ref), cache_ref = reference.stereo_cost_forward(*inputs)
    (c, v), cache = fast.stereo_cost_forward(*inputs)
    np.testing.assert_array_equal(v, v_ref)                      # the same bits of geometry
    if H > 1 and W > 1:
        assert 0 < v.sum() < v.size                              # both kinds were exercised
    assert c.dtype == dtype and c.shape == (V, D, H, W)
    np.testing.assert_allclose(c, c_ref, rtol=0, atol=tol * max(1.0, np.abs(c_ref).max()))
    dcost = rng.standard_normal(c.shape).astype(dtype)
    g_ref = reference.stereo_cost_backward(dcost, cache_ref)
    g = fast.stereo_cost_backward(dcost, cache)
    for name in ("dfeat_cur", "dfeat_prev"):
        a, b = getattr(g, name), getattr(g_ref, name)
        assert a.dtype == dtype and a.shape == (V, C, H, W), name
        np.testing.assert_allclose(a, b, rtol=0, atol=tol * max(1.0, np.abs(b).max()), err_msg=name)


def test_parity_on_the_border_cases_of_the_hand_tests(rng):
    # static camera (every border pixel exactly on the validity border), a sideways shift
    # by exactly 2 px at d = 2 and a previous camera 5 m ahead (d < 5 is behind it): the
    # masks must agree bit for bit there too
    V, C, H, W = 3, 4, 5, 7
    feat_cur, feat_prev = rng.standard_normal((2, V, C, H, W))
    K = np.tile(np.array([[8.0, 0, 3.5], [0, 8.0, 2.5], [0, 0, 1]]), (V, 1, 1))
    T = np.stack([np.eye(4), _rigid([0, 0, 0], [0.5, 0, 0]), _rigid([0, 0, 0], [0, 0, -5.0])])
    depths = np.array([1.0, 2.0, 4.0, 8.0, 3.3])
    (c_ref, v_ref), _ = reference.stereo_cost_forward(feat_cur, feat_prev, K, T, depths)
    (c, v), _ = fast.stereo_cost_forward(feat_cur, feat_prev, K, T, depths)
    assert v[0].all() and not v[2, :3].any() and v[2, 3].any()
    np.testing.assert_array_equal(v, v_ref)
    np.testing.assert_allclose(c, c_ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(c[0, 2], (feat_cur[0] * feat_prev[0]).mean(axis=0), atol=1e-15)


def test_float64_gradcheck_every_entry(rng):
    feat_cur, feat_prev, K, T, depths = _case(rng, 2, 3, 5, 7, 4)
    inputs = {"feat_cur": feat_cur, "feat_prev": feat_prev, "K": K, "T_prev_from_cur": T,
              "depths": depths}
    assert_gradcheck(fast.stereo_cost_forward,
                     lambda dy, cache: fast.stereo_cost_backward(dy[0], cache),
                     inputs, wrt=["feat_cur", "feat_prev"], rng=rng)


def test_the_twin_checks_its_inputs_like_the_reference(rng):
    feat_cur, feat_prev, K, T, depths = _case(rng, 2, 3, 5, 7, 4)
    bad_T = T.copy()
    bad_T[0, :3, :3] *= 1.1
    with pytest.raises(ValueError, match="^T_prev_from_cur:"):
        fast.stereo_cost_forward(feat_cur, feat_prev, K, bad_T, depths)
    with pytest.raises(ValueError, match="^depths:"):
        fast.stereo_cost_forward(feat_cur, feat_prev, K, T, -depths)
    with pytest.raises(ValueError, match="^feat_prev:"):
        fast.stereo_cost_forward(feat_cur, feat_prev[:, :, 1:], K, T, depths)
    (cost, _), cache = fast.stereo_cost_forward(feat_cur, feat_prev, K, T, depths)
    with pytest.raises(ValueError, match="^dcost:"):
        fast.stereo_cost_backward(cost[:, 1:], cache)
