"""The 3-D Gaussian (Eq. 1) and its covariance from a rotation and a scale (Eq. 2).

Eq. 1  A Gaussian with mean mu and covariance Sigma has the (unnormalised) value

           G(x) = exp(-1/2 (x - mu)^T Sigma^-1 (x - mu))

       at a point x. After projection (Eq. 3, ``rwref.splat.projection``) the
       compositor evaluates the 2-D version at a pixel p, with d = p - mean2d and
       the *conic* (the inverse 2x2 covariance): sigma = 1/2 d^T conic d and
       alpha = min(0.999, opacity * exp(-sigma)). :func:`gaussian_forward` is the
       3-D form, for notebooks and for checking that picture.

Eq. 2  Sigma = R S S^T R^T,  S = diag(scale),  R = R(q / |q|).

       ``scale`` is a standard deviation along each local axis (not a variance),
       and the quaternion q = (w, x, y, z) is normalised *inside* the op, so that
       an optimiser may move it freely; the backward goes through the
       normalisation. This is gsplat's convention (``quat_scale_to_covar_preci``).

Shapes: quats (N, 4) as (w, x, y, z), scales (N, 3) -> R (N, 3, 3), covars (N, 3, 3).

Backward (derived in docs/derivations/ewa_projection.md, section 1). With
M = R S and G = dL/dSigma taken as the gradient w.r.t. the *full* 3x3 matrix
(it need not be symmetric: a caller that only uses the upper triangle passes a
triangular G and gets the right answer):

    dM = (G + G^T) M,   dR = dM S  (dR_ij = dM_ij s_j),   ds_j = sum_i R_ij dM_ij,
    dq^ = dR/dq^ contracted with dR (the polynomial rule below),
    dq  = (dq^ - (dq^ . q^) q^) / |q|        (through the normalisation).

Zero quaternion: we normalise with an epsilon floor, q^ = q / max(|q|, 1e-12),
exactly as ``torch.nn.functional.normalize`` (which gsplat's pure-torch path
uses). q = 0 then gives q^ = 0, hence R = I (every entry of R is 1 or 0 plus a
quadratic in q^), so Sigma = diag(s^2), and dq = 0 because dR/dq^ vanishes at
q^ = 0. Non-differentiable point: |q| = 1e-12, where the floor starts to bite.
Below it R is no longer a rotation and dq = dq^ / 1e-12 can be huge; keep
quaternions away from zero (an optimiser never gets close in practice).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array

__all__ = ["QUAT_NORM_EPS", "quat_to_rotmat_forward", "quat_to_rotmat_backward", "QuatCache",
           "QuatGrads", "covariance_forward", "covariance_backward", "CovarianceCache",
           "CovarianceGrads", "gaussian_forward", "gaussian_backward", "GaussianCache",
           "GaussianGrads"]

# The floor of the quaternion norm (torch.nn.functional.normalize's default eps).
QUAT_NORM_EPS = 1e-12


# --------------------------------------------------------------------------- #
# Quaternion -> rotation matrix (the R of Eq. 2)
# --------------------------------------------------------------------------- #

class QuatCache(NamedTuple):
    quats_normalized: np.ndarray   # (N, 4) q^ = q / max(|q|, eps)
    norm: np.ndarray               # (N,)   |q| (the raw norm, before the floor)


class QuatGrads(NamedTuple):
    dquats: np.ndarray             # (N, 4)


def quat_to_rotmat_forward(quats: np.ndarray):
    """R(q / |q|) for quats (N, 4) = (w, x, y, z) -> (R (N, 3, 3), cache). Eq. 2.

    With q^ = (w, x, y, z) normalised,

        R = [[1 - 2(y^2 + z^2),  2(xy - wz),        2(xz + wy)],
             [2(xy + wz),        1 - 2(x^2 + z^2),  2(yz - wx)],
             [2(xz - wy),        2(yz + wx),        1 - 2(x^2 + y^2)]]

    (the active rotation; scipy's ``Rotation.from_quat`` expects (x, y, z, w)).
    q = 0 gives R = I; see the module docstring.
    """
    check_array("quats", quats, ("N", 4))
    norm = np.sqrt(np.sum(quats * quats, axis=-1))
    qn = quats / np.maximum(norm, QUAT_NORM_EPS)[:, None]
    w, x, y, z = qn[:, 0], qn[:, 1], qn[:, 2], qn[:, 3]
    R = np.empty((quats.shape[0], 3, 3), dtype=quats.dtype)
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R, QuatCache(qn, norm)


def quat_to_rotmat_backward(dR: np.ndarray, cache: QuatCache) -> QuatGrads:
    """dR (N, 3, 3) -> dquats (N, 4), through the normalisation.

    Each R_ij is a quadratic in q^; differentiating the nine entries and
    collecting terms gives (G = dR)

        dw^ = 2 [x (G21 - G12) + y (G02 - G20) + z (G10 - G01)]
        dx^ = 2 [y (G01 + G10) + z (G02 + G20) + w (G21 - G12) - 2x (G11 + G22)]
        dy^ = 2 [x (G01 + G10) + z (G12 + G21) + w (G02 - G20) - 2y (G00 + G22)]
        dz^ = 2 [x (G02 + G20) + y (G12 + G21) + w (G10 - G01) - 2z (G00 + G11)]

    and then q^ = q / |q| has Jacobian (I - q^ q^^T) / |q|, so
    dq = (dq^ - (dq^ . q^) q^) / |q|. Below the floor (|q| < eps) q^ = q / eps
    and dq = dq^ / eps (zero at q = 0).
    """
    qn, norm = cache
    check_array("dR", dR, (qn.shape[0], 3, 3), finite=False)
    w, x, y, z = qn[:, 0], qn[:, 1], qn[:, 2], qn[:, 3]
    G = dR
    dqn = np.empty_like(qn)
    dqn[:, 0] = 2 * (x * (G[:, 2, 1] - G[:, 1, 2]) + y * (G[:, 0, 2] - G[:, 2, 0])
                     + z * (G[:, 1, 0] - G[:, 0, 1]))
    dqn[:, 1] = 2 * (y * (G[:, 0, 1] + G[:, 1, 0]) + z * (G[:, 0, 2] + G[:, 2, 0])
                     + w * (G[:, 2, 1] - G[:, 1, 2]) - 2 * x * (G[:, 1, 1] + G[:, 2, 2]))
    dqn[:, 2] = 2 * (x * (G[:, 0, 1] + G[:, 1, 0]) + z * (G[:, 1, 2] + G[:, 2, 1])
                     + w * (G[:, 0, 2] - G[:, 2, 0]) - 2 * y * (G[:, 0, 0] + G[:, 2, 2]))
    dqn[:, 3] = 2 * (x * (G[:, 0, 2] + G[:, 2, 0]) + y * (G[:, 1, 2] + G[:, 2, 1])
                     + w * (G[:, 1, 0] - G[:, 0, 1]) - 2 * z * (G[:, 0, 0] + G[:, 1, 1]))
    above = norm >= QUAT_NORM_EPS
    radial = np.sum(dqn * qn, axis=-1, keepdims=True)
    # Above the floor: project out the radial part. Below it the map is linear.
    dquats = np.where(above[:, None],
                      (dqn - radial * qn) / np.maximum(norm, QUAT_NORM_EPS)[:, None],
                      dqn / QUAT_NORM_EPS)
    return QuatGrads(dquats)


# --------------------------------------------------------------------------- #
# Eq. 2: Sigma = R S S^T R^T
# --------------------------------------------------------------------------- #

class CovarianceCache(NamedTuple):
    R: np.ndarray            # (N, 3, 3) rotation from the normalised quaternion
    M: np.ndarray            # (N, 3, 3) M = R S
    scales: np.ndarray       # (N, 3)
    quat_cache: QuatCache


class CovarianceGrads(NamedTuple):
    dquats: np.ndarray       # (N, 4)
    dscales: np.ndarray      # (N, 3)


def covariance_forward(quats: np.ndarray, scales: np.ndarray):
    """Eq. 2: Sigma = R S S^T R^T = M M^T with M = R diag(scales).

    quats (N, 4) (w, x, y, z), any non-zero norm; scales (N, 3) standard
    deviations -> (covars (N, 3, 3), cache). Negative scales are allowed (only
    s^2 enters Sigma, and the gradient is still exact).
    """
    dims = check_array("quats", quats, ("N", 4))
    check_array("scales", scales, ("N", 3), dims)
    R, quat_cache = quat_to_rotmat_forward(quats)
    M = R * scales[:, None, :]                 # column j of R scaled by s_j
    covars = M @ np.swapaxes(M, 1, 2)
    return covars, CovarianceCache(R, M, scales, quat_cache)


def covariance_backward(dcovars: np.ndarray, cache: CovarianceCache) -> CovarianceGrads:
    """dcovars (N, 3, 3) -> CovarianceGrads(dquats (N, 4), dscales (N, 3)).

    ``dcovars`` is dL/dSigma w.r.t. the full, possibly non-symmetric 3x3 matrix
    (entry (i, j) and entry (j, i) are separate inputs of L). Then

        dM = (G + G^T) M,   dR_ij = dM_ij s_j,   ds_j = sum_i R_ij dM_ij,

    and dR goes through :func:`quat_to_rotmat_backward`.
    """
    R, M, scales, quat_cache = cache
    check_array("dcovars", dcovars, (R.shape[0], 3, 3), finite=False)
    dM = (dcovars + np.swapaxes(dcovars, 1, 2)) @ M
    dR = dM * scales[:, None, :]
    dscales = np.sum(R * dM, axis=1)
    dquats = quat_to_rotmat_backward(dR, quat_cache).dquats
    return CovarianceGrads(dquats, dscales)


# --------------------------------------------------------------------------- #
# Eq. 1: G(x) = exp(-1/2 (x - mu)^T Sigma^-1 (x - mu))
# --------------------------------------------------------------------------- #

class GaussianCache(NamedTuple):
    d: np.ndarray            # (N, 3) x - mu
    P: np.ndarray            # (N, 3, 3) Sigma^-1
    values: np.ndarray       # (N,) G(x)


class GaussianGrads(NamedTuple):
    dx: np.ndarray           # (N, 3)
    dmeans: np.ndarray       # (N, 3)
    dcovars: np.ndarray      # (N, 3, 3)


def gaussian_forward(x: np.ndarray, means: np.ndarray, covars: np.ndarray):
    """Eq. 1: G_n = exp(-1/2 d_n^T Sigma_n^-1 d_n), d_n = x_n - mu_n.

    x (N, 3) one point per Gaussian, means (N, 3), covars (N, 3, 3) symmetric
    positive definite -> (values (N,), cache). The 2-D splat the compositor uses
    is the same formula with the projected mean and the conic.

    Backward (P = Sigma^-1, g = dL/dG):
        dx = -g G P d  (P symmetric),  dmeans = -dx,
        dP = -1/2 g G d d^T,  dSigma = -P^T dP P^T.
    """
    dims = check_array("x", x, ("N", 3))
    check_array("means", means, ("N", 3), dims)
    check_array("covars", covars, ("N", 3, 3), dims)
    det = np.linalg.det(covars)
    if np.any(det <= 0):
        i = int(np.argmax(det <= 0))
        raise ValueError(f"covars: matrix {i} has det {det[i]!r} <= 0; Eq. 1 needs a positive "
                         "definite covariance")
    d = x - means
    P = np.linalg.inv(covars)
    maha = np.einsum("ni,nij,nj->n", d, P, d)
    values = np.exp(-0.5 * maha)
    return values, GaussianCache(d, P, values)


def gaussian_backward(dvalues: np.ndarray, cache: GaussianCache) -> GaussianGrads:
    """dvalues (N,) -> GaussianGrads(dx, dmeans, dcovars (full 3x3 gradient))."""
    d, P, values = cache
    check_array("dvalues", dvalues, (d.shape[0],), finite=False)
    gG = dvalues * values
    # d(maha)/dd = (P + P^T) d; written with both terms so a non-symmetric
    # covariance (as perturbed by a gradcheck) still gets the exact gradient.
    dx = -0.5 * gG[:, None] * ((P + np.swapaxes(P, 1, 2)) @ d[:, :, None])[:, :, 0]
    dP = -0.5 * gG[:, None, None] * d[:, :, None] * d[:, None, :]
    PT = np.swapaxes(P, 1, 2)
    dcovars = -PT @ dP @ PT
    return GaussianGrads(dx, -dx, dcovars)
