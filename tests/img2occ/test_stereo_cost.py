"""Tests for rwref.img2occ.stereo_cost: gradcheck, hand-computed warps, invariants, bad input."""

import numpy as np
import pytest

from rwref.img2occ.stereo_cost import (stereo_cost_backward, stereo_cost_forward,
                                       stereo_warp_coords)
from rwref.nn.gradcheck import assert_gradcheck

from _rigid import rigid as _rigid


def _K(V, fx, fy, cx, cy):
    return np.tile(np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), (V, 1, 1))


def _case(rng, V=2, C=3, H=5, W=7, D=4):
    """A small rig with a different, non-trivial motion per camera."""
    feat_cur = rng.standard_normal((V, C, H, W))
    feat_prev = rng.standard_normal((V, C, H, W))
    K = _K(V, 6.3, 5.9, 3.4, 2.6)
    T = np.stack([_rigid(rng.normal(0, 0.05, 3), rng.normal(0, 0.4, 3)) for _ in range(V)])
    depths = np.array([1.3, 2.0, 3.7, 8.0])[:D]
    return feat_cur, feat_prev, K, T, depths


def _cost(*args, **kw):
    (cost, valid), cache = stereo_cost_forward(*args, **kw)
    return cost, valid, cache


def test_gradcheck_every_entry_of_both_feature_maps(rng):
    feat_cur, feat_prev, K, T, depths = _case(rng)
    _, valid, _ = _cost(feat_cur, feat_prev, K, T, depths)
    assert 0.2 < valid.mean() < 0.9          # both valid and invalid samples are exercised
    inputs = {"feat_cur": feat_cur, "feat_prev": feat_prev, "K": K, "T_prev_from_cur": T,
              "depths": depths}
    assert_gradcheck(stereo_cost_forward, lambda dy, cache: stereo_cost_backward(dy[0], cache),
                     inputs, wrt=["feat_cur", "feat_prev"], rng=rng)


def test_static_camera_reads_its_own_pixels_exactly_at_every_depth(rng):
    # identity T: warped == feat_prev exactly at every pixel (borders included), any K and d
    V, C, H, W = 2, 3, 5, 7
    feat_cur, feat_prev = rng.standard_normal((2, V, C, H, W))
    K = _K(V, 5.3, 4.7, 3.1, 2.2)
    T = np.tile(np.eye(4), (V, 1, 1))
    cost, valid, cache = _cost(feat_cur, feat_prev, K, T, np.array([0.7, 1.9, 13.3]))
    assert valid.all()
    warped = cache.warped.reshape(V, 3, H, W, C).transpose(0, 1, 4, 2, 3)   # (V, D, C, H, W)
    np.testing.assert_array_equal(warped, np.broadcast_to(feat_prev[:, None], warped.shape))
    expected = (feat_cur * feat_prev).mean(axis=1)
    for d in range(3):
        np.testing.assert_allclose(cost[:, d], expected, rtol=1e-14, atol=1e-15)


def test_pure_rotation_makes_the_depth_irrelevant(rng):
    # t = 0: n = a_xy / a_z, the same bits for every depth
    feat_cur, feat_prev, K, _, depths = _case(rng, V=1)
    T = _rigid([0.03, -0.08, 0.02], [0, 0, 0])[None]
    cost, valid, _ = _cost(feat_cur, feat_prev, K, T, depths)
    assert 0 < valid[0, 0].sum() < valid[0, 0].size
    for d in range(1, len(depths)):
        np.testing.assert_array_equal(cost[0, d], cost[0, 0])
        np.testing.assert_array_equal(valid[0, d], valid[0, 0])


def test_sideways_translation_shifts_by_the_disparity(rng):
    # The current camera sits b = 0.5 m to the right of the previous one: X' = X + (b, 0, 0).
    # A point at depth d seen at u is at u' = fx (X_x + b) / d + cx = u + fx b / d in the
    # previous image. fx = 8: d = 1, 2, 4 give integer shifts 4, 2, 1 px, d = 8 half a pixel.
    C, H, W = 3, 5, 7
    feat_prev = rng.standard_normal((1, C, H, W))
    feat_cur = np.zeros_like(feat_prev)
    feat_cur[..., :W - 2] = feat_prev[..., 2:]                 # the scene truly is at d = 2 m
    feat_cur[..., W - 2:] = rng.standard_normal((1, C, H, 2))
    K = _K(1, 8.0, 8.0, 3.5, 2.5)
    T = _rigid([0, 0, 0], [0.5, 0, 0])[None]
    depths = np.array([1.0, 2.0, 4.0, 8.0])
    cost, valid, _ = _cost(feat_cur, feat_prev, K, T, depths)
    cols = np.arange(W)
    for d, shift in enumerate([4, 2, 1]):
        np.testing.assert_array_equal(valid[0, d], np.broadcast_to(cols + shift <= W - 1, (H, W)))
        n = W - shift
        direct = (feat_cur[0, :, :, :n] * feat_prev[0, :, :, shift:]).mean(axis=0)
        np.testing.assert_allclose(cost[0, d, :, :n], direct, rtol=1e-13, atol=1e-15)
        np.testing.assert_array_equal(cost[0, d, :, n:], 0.0)
    # at the true depth the cost is the mean square of the previous features
    np.testing.assert_allclose(cost[0, 1, :, :W - 2], (feat_prev[0, :, :, 2:] ** 2).mean(axis=0),
                               rtol=1e-13)
    # half a pixel: the average of the two neighbouring columns
    np.testing.assert_array_equal(valid[0, 3], np.broadcast_to(cols <= W - 2, (H, W)))
    half = 0.5 * (feat_prev[0, :, :, :-1] + feat_prev[0, :, :, 1:])
    np.testing.assert_allclose(cost[0, 3, :, :-1], (feat_cur[0, :, :, :-1] * half).mean(axis=0),
                               rtol=1e-13, atol=1e-15)


def test_matches_the_direct_projection_and_a_brute_force_sampler(rng):
    # u' = fx X'_x / X'_z + cx with X' = R (d K^-1 [u, v, 1]) + t, and tent-weight sampling
    feat_cur, feat_prev, K, T, depths = _case(rng, V=2, C=2, H=4, W=6)
    V, C, H, W = feat_cur.shape
    cost, valid, _ = _cost(feat_cur, feat_prev, K, T, depths)
    coords, in_front = stereo_warp_coords(K, T, depths, H, W)
    for v in range(V):
        for k, d in enumerate(depths):
            for i in range(H):
                for j in range(W):
                    X = d * np.linalg.solve(K[v], [j + 0.5, i + 0.5, 1.0])
                    Xp = T[v, :3, :3] @ X + T[v, :3, 3]
                    assert in_front[v, k, i, j] == (Xp[2] > 0.1)
                    if not in_front[v, k, i, j]:
                        assert not valid[v, k, i, j] and cost[v, k, i, j] == 0
                        continue
                    up, vp = (K[v] @ (Xp / Xp[2]))[:2]
                    np.testing.assert_allclose(coords[v, k, i, j], [up, vp], rtol=0, atol=1e-9)
                    inside = 0.5 <= up <= W - 0.5 and 0.5 <= vp <= H - 0.5
                    assert valid[v, k, i, j] == inside
                    wx = np.maximum(0, 1 - np.abs(up - 0.5 - np.arange(W)))
                    wy = np.maximum(0, 1 - np.abs(vp - 0.5 - np.arange(H)))
                    sample = np.einsum("chw,h,w->c", feat_prev[v], wy, wx) * inside
                    np.testing.assert_allclose(cost[v, k, i, j],
                                               np.mean(feat_cur[v, :, i, j] * sample), atol=1e-12)
    assert 0 < valid.sum() < valid.size


def test_points_behind_or_too_close_to_the_previous_camera_are_invalid(rng):
    # the previous camera is 5 m ahead on the current optical axis: X' = X - (0, 0, 5)
    C, H, W = 3, 5, 7
    feat_cur, feat_prev = rng.standard_normal((2, 1, C, H, W))
    K = _K(1, 6.0, 6.0, 3.5, 2.5)                  # pixel (2, 3) is on the optical axis
    T = _rigid([0, 0, 0], [0, 0, -5.0])[None]
    depths = np.array([2.0, 4.95, 5.05, 10.0])     # z' = -3, -0.05, 0.05 (< near), 5
    cost, valid, cache = _cost(feat_cur, feat_prev, K, T, depths)
    assert not valid[0, :3].any() and (cost[0, :3] == 0).all()
    assert valid[0, 3, 2, 3] and cost[0, 3, 2, 3] != 0
    # invalid samples get no gradient, to either feature map
    dcost = np.zeros_like(cost)
    dcost[0, :3] = rng.standard_normal((3, H, W))
    g = stereo_cost_backward(dcost, cache)
    assert not g.dfeat_cur.any() and not g.dfeat_prev.any()
    # the near plane decides z' = 0.05 m: on the axis the pixel maps onto itself
    _, valid_near, _ = _cost(feat_cur, feat_prev, K, T, depths, near=0.01)
    assert valid_near[0, 2, 2, 3] and not valid_near[0, 1].any()
    # turned around (180 degrees about y): nothing is in front
    _, valid_back, _ = _cost(feat_cur, feat_prev, K, _rigid([0, np.pi, 0], [0, 0, 0])[None],
                             depths)
    assert not valid_back.any()


def test_cost_is_linear_in_each_feature_map(rng):
    feat_cur, feat_prev, K, T, depths = _case(rng)
    other = rng.standard_normal(feat_cur.shape)
    a, b = 1.7, -0.6
    c1, _, _ = _cost(feat_cur, feat_prev, K, T, depths)
    c2, _, _ = _cost(other, feat_prev, K, T, depths)
    c12, _, _ = _cost(a * feat_cur + b * other, feat_prev, K, T, depths)
    np.testing.assert_allclose(c12, a * c1 + b * c2, rtol=1e-12, atol=1e-14)
    c3, _, _ = _cost(feat_cur, other, K, T, depths)
    c13, _, _ = _cost(feat_cur, a * feat_prev + b * other, K, T, depths)
    np.testing.assert_allclose(c13, a * c1 + b * c3, rtol=1e-12, atol=1e-14)


def test_float32_features_give_float32_outputs(rng):
    feat_cur, feat_prev, K, T, depths = _case(rng)
    f32 = [feat_cur.astype(np.float32), feat_prev.astype(np.float32)]
    cost32, valid32, cache = _cost(*f32, K, T, depths)
    cost64, valid64, _ = _cost(feat_cur, feat_prev, K, T, depths)
    assert cost32.dtype == np.float32
    np.testing.assert_array_equal(valid32, valid64)   # the geometry is float64 for both
    np.testing.assert_allclose(cost32, cost64, atol=1e-6)
    g = stereo_cost_backward(np.ones_like(cost32), cache)
    assert g.dfeat_cur.dtype == g.dfeat_prev.dtype == np.float32


def _bad_inputs():
    """[(argument, bad value, why)]: each must raise a ValueError naming the argument."""
    feat_cur, feat_prev, K, T, depths = _case(np.random.default_rng(0))
    nan_cur = feat_cur.copy()
    nan_cur[1, 2, 3, 4] = np.nan
    inf_prev = feat_prev.copy()
    inf_prev[0, 0, 0, 0] = np.inf
    skew, flat_fx = K.copy(), K.copy()
    skew[0, 0, 1] = 0.1
    flat_fx[1, 0, 0] = 0.0
    scaled, sheared, reflected, last_row, nan_T = (T.copy() for _ in range(5))
    scaled[0, :3, :3] *= 1.1
    sheared[1, 0, 1] += 0.05
    reflected[0, :3, 0] *= -1
    last_row[1, 3, 2] = 0.2
    nan_T[0, 1, 3] = np.nan
    return [
        ("feat_cur", feat_cur[0], "no camera axis"),
        ("feat_prev", feat_prev[:, :, :4], "H differs"),
        ("feat_prev", feat_prev[:, :2], "C differs"),
        ("feat_prev", feat_prev.astype(np.float32), "dtype differs"),
        ("feat_cur", nan_cur, "NaN"),
        ("feat_prev", inf_prev, "inf"),
        ("K", K[0], "no camera axis"),
        ("K", skew, "skew"),
        ("K", flat_fx, "fx = 0"),
        ("T_prev_from_cur", T[:1], "V differs"),
        ("T_prev_from_cur", scaled, "scaled"),
        ("T_prev_from_cur", sheared, "sheared"),
        ("T_prev_from_cur", reflected, "det -1"),
        ("T_prev_from_cur", last_row, "last row"),
        ("T_prev_from_cur", nan_T, "NaN"),
        ("depths", depths[None], "2-D"),
        ("depths", np.array([1.0, 0.0, 3.0]), "zero"),
        ("depths", np.array([2.0, -1.0]), "negative"),
        ("depths", np.array([2.0, np.nan]), "NaN"),
        ("near", -0.1, "negative"),
    ]


BAD_INPUTS = _bad_inputs()


@pytest.mark.parametrize("arg, value, why", BAD_INPUTS,
                         ids=[f"{a}-{w}" for a, _, w in BAD_INPUTS])
def test_bad_input_names_the_argument(arg, value, why):
    feat_cur, feat_prev, K, T, depths = _case(np.random.default_rng(0))
    args = {"feat_cur": feat_cur, "feat_prev": feat_prev, "K": K, "T_prev_from_cur": T,
            "depths": depths, "near": 0.1}
    args[arg] = value
    with pytest.raises(ValueError, match=rf"^{arg}:"):
        stereo_cost_forward(**args)


def test_bad_cotangent_shape(rng):
    feat_cur, feat_prev, K, T, depths = _case(rng)
    cost, _, cache = _cost(feat_cur, feat_prev, K, T, depths)
    with pytest.raises(ValueError, match="dcost"):
        stereo_cost_backward(cost[:, :2], cache)
