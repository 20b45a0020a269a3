"""Eq. 1-2: quaternion -> R, Sigma = R S S^T R^T, and the Gaussian G(x)."""

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rwref.nn.gradcheck import assert_gradcheck
from rwref.splat.covariance import (covariance_backward, covariance_forward, gaussian_backward,
                                    gaussian_forward, quat_to_rotmat_backward,
                                    quat_to_rotmat_forward)


def test_identity_quaternion_gives_diagonal_covariance():
    scales = np.array([[0.5, 2.0, 3.0], [1.0, 0.1, 0.2]])
    for w in (1.0, 2.5):   # the norm does not matter: normalised inside
        quats = np.array([[w, 0, 0, 0], [w, 0, 0, 0]], dtype=float)
        covars, _ = covariance_forward(quats, scales)
        np.testing.assert_allclose(covars[0], np.diag([0.25, 4.0, 9.0]), atol=1e-15)
        np.testing.assert_allclose(covars[1], np.diag([1.0, 0.01, 0.04]), atol=1e-15)


def test_quarter_turn_about_z_swaps_x_and_y():
    c = np.sqrt(0.5)
    R, _ = quat_to_rotmat_forward(np.array([[c, 0.0, 0.0, c]]))   # (w, x, y, z)
    np.testing.assert_allclose(R[0], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    covars, _ = covariance_forward(np.array([[c, 0.0, 0.0, c]]), np.array([[1.0, 2.0, 3.0]]))
    np.testing.assert_allclose(covars[0], np.diag([4.0, 1.0, 9.0]), atol=1e-14)


def test_rotation_matches_scipy_with_wxyz_order(rng):
    quats = rng.standard_normal((10, 4))
    R, cache = quat_to_rotmat_forward(quats)
    ref = Rotation.from_quat(quats[:, [1, 2, 3, 0]]).as_matrix()   # scipy wants (x, y, z, w)
    np.testing.assert_allclose(R, ref, atol=1e-14)
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(cache.quats_normalized, axis=1), 1.0)


def test_covariance_is_symmetric_psd_and_scale_sign_free(rng):
    quats = rng.standard_normal((8, 4))
    scales = rng.uniform(0.1, 2.0, (8, 3))
    covars, _ = covariance_forward(quats, scales)
    np.testing.assert_allclose(covars, np.swapaxes(covars, 1, 2), atol=1e-15)
    ev = np.linalg.eigvalsh(covars)
    np.testing.assert_allclose(np.sort(ev, axis=1), np.sort(scales**2, axis=1), rtol=1e-12)
    flipped, _ = covariance_forward(quats, scales * np.array([-1.0, 1.0, -1.0]))
    np.testing.assert_allclose(flipped, covars, atol=1e-15)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gradcheck_covariance(seed):
    rng = np.random.default_rng(seed)
    quats = rng.standard_normal((5, 4)) * rng.uniform(0.3, 3.0, (5, 1))
    scales = rng.uniform(-1.0, 1.0, (5, 3))
    assert_gradcheck(covariance_forward, covariance_backward, dict(quats=quats, scales=scales),
                     rng=rng)


def test_gradcheck_quat_to_rotmat(rng):
    quats = rng.standard_normal((6, 4)) * 2.0
    assert_gradcheck(quat_to_rotmat_forward, quat_to_rotmat_backward, dict(quats=quats), rng=rng)


def test_only_the_symmetric_part_of_dcovars_matters(rng):
    # A plausible wrong backward, dM = 2 G M (assuming G symmetric), would give
    # different answers for G and G^T; the true gradient cannot (Sigma = Sigma^T).
    quats = rng.standard_normal((4, 4))
    scales = rng.uniform(0.1, 1.0, (4, 3))
    _, cache = covariance_forward(quats, scales)
    G = rng.standard_normal((4, 3, 3))
    a = covariance_backward(G, cache)
    b = covariance_backward(np.swapaxes(G, 1, 2), cache)
    np.testing.assert_allclose(a.dquats, b.dquats, atol=1e-14)
    np.testing.assert_allclose(a.dscales, b.dscales, atol=1e-14)
    # (dscales only sees diag(R^T G R), which is symmetric-part-only anyway;
    # the wrong rule shows up in dquats.)
    wrong_dR = (2 * G @ cache.M) * scales[:, None, :]
    wrong_dquats = quat_to_rotmat_backward(wrong_dR, cache.quat_cache).dquats
    assert np.max(np.abs(wrong_dquats - a.dquats)) > 1e-2


def test_quaternion_gradient_is_tangent(rng):
    quats = rng.standard_normal((6, 4))
    _, cache = covariance_forward(quats, rng.uniform(0.1, 1.0, (6, 3)))
    g = covariance_backward(rng.standard_normal((6, 3, 3)), cache)
    # Scaling q does not change R, so dL/dq is orthogonal to q.
    np.testing.assert_allclose(np.sum(g.dquats * quats, axis=1), 0.0, atol=1e-12)


def test_zero_quaternion_is_identity_without_nan():
    quats = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
    scales = np.array([[0.5, 1.0, 2.0], [0.5, 1.0, 2.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        covars, cache = covariance_forward(quats, scales)
        g = covariance_backward(np.ones((2, 3, 3)), cache)
    np.testing.assert_array_equal(cache.R[0], np.eye(3))
    np.testing.assert_allclose(covars[0], np.diag([0.25, 1.0, 4.0]))
    np.testing.assert_array_equal(g.dquats[0], 0.0)
    assert np.all(np.isfinite(g.dscales))


def test_gaussian_eq1_values():
    quats = np.array([[0.9, 0.3, -0.2, 0.1]])
    scales = np.array([[0.5, 1.5, 2.0]])
    covars, cache = covariance_forward(quats, scales)
    mu = np.array([[1.0, -2.0, 0.5]])
    v0, _ = gaussian_forward(mu, mu, covars)
    np.testing.assert_allclose(v0, 1.0)
    # One standard deviation along the second local axis: G = exp(-1/2).
    x = mu + scales[0, 1] * cache.R[0][:, 1]
    v1, _ = gaussian_forward(x, mu, covars)
    np.testing.assert_allclose(v1, np.exp(-0.5), rtol=1e-12)


def test_gradcheck_gaussian_eq1(rng):
    quats = rng.standard_normal((5, 4))
    covars, cache = covariance_forward(quats, rng.uniform(0.5, 1.5, (5, 3)))
    means = rng.standard_normal((5, 3))
    x = means + np.einsum("nij,nj->ni", cache.M, rng.standard_normal((5, 3)))
    assert_gradcheck(gaussian_forward, gaussian_backward, dict(x=x, means=means, covars=covars),
                     rng=rng)


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="scales: axis 0"):
        covariance_forward(np.ones((3, 4)), np.ones((2, 3)))
    with pytest.raises(ValueError, match="quats: expected 2 dims"):
        covariance_forward(np.ones(4), np.ones((1, 3)))
    q = np.ones((2, 4))
    q[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"quats: non-finite value nan at index \(1, 2\)"):
        covariance_forward(q, np.ones((2, 3)))
    with pytest.raises(ValueError, match="covars: matrix 0 has det"):
        gaussian_forward(np.zeros((1, 3)), np.zeros((1, 3)), -np.eye(3)[None])
