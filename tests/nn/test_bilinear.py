"""Tests for rwref.nn.bilinear: pixel-centre convention, validity, brute force, gradchecks."""

import numpy as np
import pytest

from rwref.nn.bilinear import bilinear_sample_backward, bilinear_sample_forward
from rwref.nn.gradcheck import assert_gradcheck


def _brute_force(F, coords):
    """Per-sample loop over the definition (pixel centre at index + 0.5)."""
    B, C, H, W = F.shape
    N = coords.shape[1]
    out = np.zeros((B, N, C))
    valid = np.zeros((B, N), bool)
    for b in range(B):
        for n in range(N):
            u, v = coords[b, n]
            if not (0.5 <= u <= W - 0.5 and 0.5 <= v <= H - 0.5):
                continue
            valid[b, n] = True
            x, y = u - 0.5, v - 0.5
            for i in range(H):
                for j in range(W):
                    # tent weights max(0, 1 - |x - j|): the same interpolant, written differently
                    w = max(0.0, 1 - abs(x - j)) * max(0.0, 1 - abs(y - i))
                    out[b, n] += w * F[b, :, i, j]
    return out, valid


def _interior_coords(rng, B, N, H, W, margin=0.1):
    """Valid coords whose fractional part keeps ``margin`` from the integer crossings."""
    cu = rng.integers(0, W - 1, (B, N)) + rng.uniform(margin, 1 - margin, (B, N))
    cv = rng.integers(0, H - 1, (B, N)) + rng.uniform(margin, 1 - margin, (B, N))
    return np.stack([cu + 0.5, cv + 0.5], axis=-1)


def _fwd_samples(features, coords):
    (samples, _), cache = bilinear_sample_forward(features, coords)
    return samples, cache


@pytest.mark.parametrize("B,C,H,W,N", [(2, 3, 4, 5, 7), (3, 1, 2, 6, 4), (2, 4, 5, 2, 5)])
def test_gradcheck_every_entry(B, C, H, W, N, rng):
    F = rng.standard_normal((B, C, H, W))
    coords = _interior_coords(rng, B, N, H, W)
    coords[0, 0] = [-3.0, 1.0]                 # invalid samples (far from the border) too
    coords[-1, -1] = [1.0, H + 2.0]
    assert_gradcheck(_fwd_samples, bilinear_sample_backward, {"features": F, "coords": coords},
                     rng=rng)


def test_matches_brute_force(rng):
    B, C, H, W, N = 2, 3, 4, 6, 40
    F = rng.standard_normal((B, C, H, W))
    coords = np.stack([rng.uniform(-1, W + 1, (B, N)), rng.uniform(-1, H + 1, (B, N))], -1)
    (s, valid), _ = bilinear_sample_forward(F, coords)
    ref_s, ref_valid = _brute_force(F, coords)
    np.testing.assert_array_equal(valid, ref_valid)
    assert 0 < valid.sum() < valid.size       # both kinds were exercised
    np.testing.assert_allclose(s, ref_s, rtol=1e-12, atol=1e-14)


def test_pixel_centres_return_the_pixel_exactly(rng):
    B, C, H, W = 2, 3, 4, 5
    F = rng.standard_normal((B, C, H, W))
    ii, jj = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    coords = np.stack([jj.ravel() + 0.5, ii.ravel() + 0.5], -1)[None].repeat(B, 0)
    (s, valid), _ = bilinear_sample_forward(F, coords)
    assert valid.all()
    # Exactly (not approximately) the pixel value, including the last row/column.
    np.testing.assert_array_equal(s, F.reshape(B, C, H * W).transpose(0, 2, 1))
    # u = 0.5 is column 0 (a corner-aligned convention would put column 0 at u = 0).
    (s0, _), _ = bilinear_sample_forward(F, np.array([[[0.5, 0.5]], [[0.5, 0.5]]]))
    np.testing.assert_array_equal(s0[:, 0], F[:, :, 0, 0])


def test_midpoints_average_neighbours():
    F = np.arange(12.0).reshape(1, 1, 3, 4)         # F[i, j] = 4 i + j
    coords = np.array([[[1.0, 0.5], [0.5, 1.0], [1.0, 1.0], [2.25, 2.0]]])
    (s, _), _ = bilinear_sample_forward(F, coords)
    # (u, v) -> (x, y) = (u - .5, v - .5); F is linear, so s = 4 y + x.
    np.testing.assert_allclose(s[0, :, 0], [0.5, 2.0, 2.5, 1.75 + 6.0], rtol=1e-15)


def test_validity_borders_and_zero_gradient():
    B, C, H, W = 1, 2, 3, 4
    F = np.arange(24.0).reshape(B, C, H, W) + 1.0
    coords = np.array([[[0.5, 0.5], [W - 0.5, H - 0.5], [0.5 - 1e-9, 1.0], [W - 0.5 + 1e-9, 1.0],
                        [1.0, 0.5 - 1e-9], [1.0, H - 0.5 + 1e-9], [2.0, 1.5]]])
    (s, valid), cache = bilinear_sample_forward(F, coords)
    np.testing.assert_array_equal(valid, [[True, True, False, False, False, False, True]])
    np.testing.assert_array_equal(s[0, 1], F[0, :, H - 1, W - 1])   # last centre, exactly
    np.testing.assert_array_equal(s[0, 2:6], 0.0)
    g = bilinear_sample_backward(np.ones((B, 7, C)), cache)
    np.testing.assert_array_equal(g.dcoords[0, 2:6], 0.0)
    # dfeatures collects only the valid samples' weights (each row of A sums to 1).
    np.testing.assert_allclose(g.dfeatures.sum(axis=(2, 3)), 3.0, rtol=1e-15)


def test_shared_pixels_accumulate_in_dfeatures():
    F = np.zeros((1, 1, 2, 2))
    coords = np.array([[[0.5, 0.5]] * 3 + [[1.0, 0.5]]])          # 3x pixel (0,0), 1 midpoint
    _, cache = bilinear_sample_forward(F, coords)
    g = bilinear_sample_backward(np.ones((1, 4, 1)), cache)
    np.testing.assert_allclose(g.dfeatures[0, 0], [[3.5, 0.5], [0.0, 0.0]], rtol=1e-15)


def test_coord_gradient_is_the_cell_slope():
    F = np.arange(12.0).reshape(1, 1, 3, 4)          # slope 1 along u, 4 along v
    coords = np.array([[[1.3, 1.7], [2.9, 0.6]]])
    _, cache = bilinear_sample_forward(F, coords)
    g = bilinear_sample_backward(np.ones((1, 2, 1)), cache)
    np.testing.assert_allclose(g.dcoords[0], [[1.0, 4.0], [1.0, 4.0]], rtol=1e-14)


def test_single_row_or_column_maps():
    F = np.arange(3.0).reshape(1, 1, 1, 3)           # H = 1: only v = 0.5 is valid
    (s, valid), cache = bilinear_sample_forward(F, np.array([[[1.0, 0.5], [1.0, 0.6]]]))
    np.testing.assert_array_equal(valid, [[True, False]])
    np.testing.assert_allclose(s[0, :, 0], [0.5, 0.0], rtol=1e-15)
    g = bilinear_sample_backward(np.ones((1, 2, 1)), cache)
    np.testing.assert_allclose(g.dfeatures[0, 0, 0], [0.5, 0.5, 0.0], rtol=1e-15)
    np.testing.assert_allclose(g.dcoords[0, 0], [1.0, 0.0], atol=1e-15)


def test_float32_stays_float32(rng):
    F = rng.standard_normal((2, 3, 4, 5)).astype(np.float32)
    coords = _interior_coords(rng, 2, 6, 4, 5).astype(np.float32)
    (s, _), cache = bilinear_sample_forward(F, coords)
    g = bilinear_sample_backward(np.ones_like(s), cache)
    assert s.dtype == g.dfeatures.dtype == g.dcoords.dtype == np.float32
    assert g.dfeatures.shape == F.shape and g.dcoords.shape == coords.shape


def test_bad_inputs(rng):
    F = np.ones((2, 3, 4, 5))
    with pytest.raises(ValueError, match="coords: axis 2 has size 3"):
        bilinear_sample_forward(F, np.ones((2, 4, 3)))
    with pytest.raises(ValueError, match="coords: axis 0 \\(B\\)"):
        bilinear_sample_forward(F, np.ones((3, 4, 2)))
    with pytest.raises(ValueError, match="features: expected 4 dims"):
        bilinear_sample_forward(np.ones((3, 4, 5)), np.ones((3, 4, 2)))
    bad = np.ones((2, 4, 2))
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match="coords: non-finite value nan at index \\(1, 2, 0\\)"):
        bilinear_sample_forward(F, bad)
    with pytest.raises(TypeError, match="features: expected float32 or float64"):
        bilinear_sample_forward(np.ones((2, 3, 4, 5), int), np.ones((2, 4, 2)))
    _, cache = bilinear_sample_forward(F, np.ones((2, 4, 2)))
    with pytest.raises(ValueError, match="dsamples"):
        bilinear_sample_backward(np.ones((2, 4, 2)), cache)
