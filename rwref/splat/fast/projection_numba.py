"""EWA projection (Eq. 2-3) as one parallel Numba pass: the fast twin of ``projection``.

Same contract as ``projection.project_forward`` / ``project_backward`` on the quats +
scales path: the same checks, :class:`ProjectedGaussians`, :class:`ProjectionGrads` and
dtypes, equal up to the order of floating-point operations
(``tests/splat/fast/test_projection_numba.py``). The reference's docstring has the maths,
the culling and the non-differentiable points, ``docs/derivations/ewa_projection.md``
the backward. No ``covars=`` path (use the reference). Also the twin of render()'s
pre-cull, :func:`camera_candidates_numba`.

Why: in render() of the (b) scene of ``rwref bench splat`` (62,509 Gaussians, 6
cameras) the NumPy projection was serial, ~0.1 s in the forward and again in the
backward, so the whole render gained little from a second thread.

Layout (none of it changes a result)
------------------------------------
* One ``prange`` per direction over fixed chunks of ``CHUNK`` Gaussians. A chunk
  allocates its few 3x3 scratch matrices once, then treats its Gaussians one by one:
  Eq. 2 (R of the normalised quaternion, Sigma = M M^T), the camera frame, the clamped
  EWA Jacobian, Eq. 3 and the culling. Small inputs run the same chunks serially.
* float64 arithmetic whatever the input dtype. The reference, too, computes mostly in
  float64 in render() (its camera frame takes the float64 viewmat's dtype, Sigma' is
  always float64) but rounds Sigma and J to float32 for float32 inputs; the float32
  parity test allows for that. Outputs come back in the reference's dtypes.
* Cache: the inputs (float32 or float64, read as float64), camera constants, the
  ``valid`` mask. The backward recomputes
  every per-Gaussian intermediate (cheaper than storing and re-reading ~50 numbers).
* dviewmat sums over all Gaussians: chunk c adds its Gaussians into its own row
  ``partial[c]`` (no two threads write one place), the rows are summed afterwards.
  Fixed chunks: the result does not depend on the number of threads.
* Sigma, Sigma_c, Sigma' and their cotangents are symmetric here (Sigma comes from
  Eq. 2), so the reference's pairs of transposed terms, e.g.
  dJ = dS J Sigma_c^T + dS^T J Sigma_c, become one doubled term.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from numba import njit, prange

from ...core.checks import check_array
from ..covariance import QUAT_NORM_EPS
from ..projection import (RADIUS_SIGMAS, ProjectedGaussians, ProjectionGrads, _check_camera,
                         _cotangent, clamp_limits)

__all__ = ["CHUNK", "ProjectionNumbaCache", "project_forward_numba", "project_backward_numba",
           "camera_candidates_numba"]

CHUNK = 256      # Gaussians per prange task (and per row of the dviewmat partial sums)
# Below this many Gaussians a serial driver runs the same chunks: waking the thread pool
# costs more than the work (on a busy machine, milliseconds).
PARALLEL_MIN_GAUSSIANS = 2048

# Camera constants, one float64 vector: the indices.
_FX, _FY, _CX, _CY, _LXN, _LXP, _LYN, _LYP, _EPS2D, _NEAR, _FAR, _W, _H = range(13)


class ProjectionNumbaCache(NamedTuple):
    means: np.ndarray       # (N, 3) the inputs, float32 or float64 (not copied if they are
    quats: np.ndarray       # (N, 4)  contiguous); the backward recomputes every
    scales: np.ndarray      # (N, 3)  intermediate from them, in float64
    viewmat: np.ndarray     # (4, 4) float64
    cam: np.ndarray         # (13,) float64 camera constants, see _FX ... _H
    valid: np.ndarray       # (N,) bool, radii > 0
    antialiased: bool
    quats_dtype: np.dtype   # dquats comes back in it, as in the reference


@njit(cache=True)
def _num_chunks(n):
    return (n + CHUNK - 1) // CHUNK


def _use_threads(n: int) -> bool:
    return numba.get_num_threads() > 1 and n >= PARALLEL_MIN_GAUSSIANS


# --------------------------------------------------------------------------- #
# Per-Gaussian steps, shared by the forward and the backward kernel
# --------------------------------------------------------------------------- #

@njit(cache=True, inline="always")
def _covariance(quats, scales, g, R, M, Sig):
    """Eq. 2 for Gaussian g: R = R(q / max(|q|, eps)) (w, x, y, z), M = R S,
    Sigma = M M^T (symmetric by construction). Returns (w, x, y, z) normalised and |q|.
    As in covariance.py, q = 0 gives q^ = 0, hence R = I."""
    # Loaded as float64: float32 inputs must not be squared in float32. (Everywhere else
    # an input meets a float64 operand first, which promotes it exactly.)
    qw, qx = np.float64(quats[g, 0]), np.float64(quats[g, 1])
    qy, qz = np.float64(quats[g, 2]), np.float64(quats[g, 3])
    norm = np.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    d = max(norm, QUAT_NORM_EPS)
    w, x, y, z = qw / d, qx / d, qy / d, qz / d
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)
    for i in range(3):
        for j in range(3):
            M[i, j] = R[i, j] * np.float64(scales[g, j])
    for i in range(3):
        for j in range(3):
            Sig[i, j] = M[i, 0] * M[j, 0] + M[i, 1] * M[j, 1] + M[i, 2] * M[j, 2]
    return w, x, y, z, norm


@njit(cache=True, inline="always")
def _to_camera(means, g, view, Sig, t, P, Sc):
    """t = W mu + t_v, P = W Sigma, Sigma_c = P W^T (step 1 of the reference)."""
    for i in range(3):
        t[i] = (view[i, 0] * means[g, 0] + view[i, 1] * means[g, 1] + view[i, 2] * means[g, 2]
                + view[i, 3])
        for j in range(3):
            P[i, j] = view[i, 0] * Sig[0, j] + view[i, 1] * Sig[1, j] + view[i, 2] * Sig[2, j]
    for i in range(3):
        for j in range(3):
            Sc[i, j] = P[i, 0] * view[j, 0] + P[i, 1] * view[j, 1] + P[i, 2] * view[j, 2]


@njit(cache=True, inline="always")
def _clamp(r, lim_neg, lim_pos):
    """(clip(r, -lim_neg, lim_pos), clamped?). On the boundary: unclamped, as the reference."""
    if r < -lim_neg:
        return -lim_neg, True
    if r > lim_pos:
        return lim_pos, True
    return r, False


@njit(cache=True, inline="always")
def _jacobian(cam, t, Sc, J, JS):
    """Step 3-4: the clamped EWA Jacobian J (2 x 3), JS = J Sigma_c and
    C = J Sigma_c J^T. Returns (tx, ty, clamped_x, clamped_y, C00, C01, C11)."""
    fx, fy = cam[_FX], cam[_FY]
    x, y, z = t[0], t[1], t[2]
    rx, clamped_x = _clamp(x / z, cam[_LXN], cam[_LXP])
    ry, clamped_y = _clamp(y / z, cam[_LYN], cam[_LYP])
    tx, ty = z * rx, z * ry
    J[0, 0], J[0, 1], J[0, 2] = fx / z, 0.0, -fx * tx / (z * z)
    J[1, 0], J[1, 1], J[1, 2] = 0.0, fy / z, -fy * ty / (z * z)
    for a in range(2):
        for k in range(3):
            JS[a, k] = J[a, 0] * Sc[0, k] + J[a, 1] * Sc[1, k] + J[a, 2] * Sc[2, k]
    c00 = JS[0, 0] * J[0, 0] + JS[0, 2] * J[0, 2]       # J[0, 1] = 0
    c01 = JS[0, 1] * J[1, 1] + JS[0, 2] * J[1, 2]       # J[1, 0] = 0
    c11 = JS[1, 1] * J[1, 1] + JS[1, 2] * J[1, 2]
    return tx, ty, clamped_x, clamped_y, c00, c01, c11


@njit(cache=True, inline="always")
def _kept(cam, u, v, s00, s11, det):
    """The reference's culling after the depth test: (kept?, rx, ry), radius_k =
    ceil(3.33 sqrt(Sigma'_kk)); Sigma' = [[s00, .], [., s11]] with determinant det,
    (u, v) the pixel mean."""
    if not (det > 0 and s00 > 0 and s11 > 0):
        return False, 0.0, 0.0
    rx = np.ceil(RADIUS_SIGMAS * np.sqrt(s00))
    ry = np.ceil(RADIUS_SIGMAS * np.sqrt(s11))
    if u + rx <= 0 or u - rx >= cam[_W] or v + ry <= 0 or v - ry >= cam[_H]:
        return False, 0.0, 0.0
    return rx > 0 and ry > 0, rx, ry


# --------------------------------------------------------------------------- #
# Forward
# --------------------------------------------------------------------------- #

@njit(cache=True)
def _forward_chunk(c, ins, outs, antialiased):
    """Gaussians c * CHUNK ... of the forward: steps 1-6 of the reference. The outputs
    arrive zeroed, the rows of culled Gaussians stay so (radii 0 means culled)."""
    means, quats, scales, view, cam = ins
    means2d, conics, depths, radii, comp, valid = outs
    eps2d = cam[_EPS2D]
    R, M, Sig = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    P, Sc = np.empty((3, 3)), np.empty((3, 3))
    J, JS, t = np.empty((2, 3)), np.empty((2, 3)), np.empty(3)
    for g in range(c * CHUNK, min(means.shape[0], (c + 1) * CHUNK)):
        _covariance(quats, scales, g, R, M, Sig)
        _to_camera(means, g, view, Sig, t, P, Sc)
        z = t[2]
        if not (z >= cam[_NEAR] and z <= cam[_FAR]):
            continue                                   # no division by ~0 below
        _, _, _, _, c00, c01, c11 = _jacobian(cam, t, Sc, J, JS)
        s00, s01, s11 = c00 + eps2d, c01, c11 + eps2d   # Sigma' = C + eps2d I
        det = s00 * s11 - s01 * s01
        u = cam[_FX] * (t[0] / z) + cam[_CX]              # the unclamped pixel mean
        v = cam[_FY] * (t[1] / z) + cam[_CY]
        keep, rx, ry = _kept(cam, u, v, s00, s11, det)
        if not keep:
            continue                                   # culled rows stay 0
        valid[g] = True
        radii[g, 0], radii[g, 1] = np.int32(rx), np.int32(ry)
        means2d[g, 0], means2d[g, 1], depths[g] = u, v, z
        conics[g, 0], conics[g, 1], conics[g, 2] = s11 / det, -s01 / det, s00 / det
        if antialiased:
            comp[g] = np.sqrt(max(0.0, (c00 * c11 - c01 * c01) / det))


@njit(cache=True, parallel=True)
def _forward_parallel(ins, outs, antialiased):
    for c in prange(_num_chunks(ins[0].shape[0])):
        _forward_chunk(c, ins, outs, antialiased)


@njit(cache=True)
def _forward_serial(ins, outs, antialiased):
    for c in range(_num_chunks(ins[0].shape[0])):
        _forward_chunk(c, ins, outs, antialiased)


def _output_dtypes(means, viewmat, antialiased):
    """The reference's output dtypes: means2d and depths in the camera frame's
    result_type(means, viewmat); conics in float64 (its Sigma' adds a float64
    eps2d * eye(2)); compensation float64 when antialiased, else ones in means.dtype."""
    cam_dt = np.result_type(means.dtype, viewmat.dtype)
    return cam_dt, (np.float64 if antialiased else means.dtype)


def _camera_constants(viewmat, K, width, height, near, far, eps2d) -> np.ndarray:
    cam = np.zeros(13)
    cam[[_FX, _FY, _CX, _CY]] = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    cam[[_LXN, _LXP, _LYN, _LYP]] = clamp_limits(K, width, height)
    cam[[_EPS2D, _NEAR, _FAR, _W, _H]] = eps2d, near, far, width, height
    return cam


def project_forward_numba(means, quats, scales, viewmat, K, width, height, near=0.01, far=1e10,
                          eps2d=0.3, antialiased=False, *, check_finite=True):
    """Eq. 2-3 for N Gaussians in one camera, parallel -> (ProjectedGaussians, cache).

    The twin of ``project_forward(means, quats, scales, viewmat, K, width, height, near,
    far, eps2d, antialiased)``: the same checks and error messages, the same outputs.
    ``check_finite=False`` skips the finite check of means, quats and scales (their
    shapes are still checked): render() checks the whole scene once, not every camera's
    rows again.
    """
    if quats is None or scales is None:
        raise ValueError("project_forward_numba: pass quats and scales (the Numba twin has "
                         "no covars= path; use projection.project_forward for that)")
    dims = check_array("means", means, ("N", 3), finite=check_finite)   # the reference's
    check_array("quats", quats, ("N", 4), dims, finite=check_finite)     # checks, in order
    check_array("scales", scales, ("N", 3), dims, finite=check_finite)
    _check_camera(viewmat, K, width, height, near, far, eps2d)
    n = means.shape[0]
    cam = _camera_constants(viewmat, K, width, height, near, far, eps2d)
    # float32 inputs are read as they are (the kernels compute in float64 all the same): a
    # float64 copy of every camera's rows cost ~0.2 ms per camera, serial.
    f64 = [np.ascontiguousarray(a, dtype=a.dtype if a.dtype in (np.float32, np.float64)
                                else np.float64) for a in (means, quats, scales)]
    f64.append(np.ascontiguousarray(viewmat, dtype=np.float64))
    means2d, conics, comp = np.zeros((n, 2)), np.zeros((n, 3)), np.zeros(n)
    depths, radii, valid = np.zeros(n), np.zeros((n, 2), np.int32), np.zeros(n, np.bool_)
    driver = _forward_parallel if _use_threads(n) else _forward_serial
    driver((*f64, cam), (means2d, conics, depths, radii, comp, valid), bool(antialiased))
    cam_dt, comp_dt = _output_dtypes(means, viewmat, antialiased)
    if not antialiased:
        comp = np.ones(n, comp_dt)
    out = ProjectedGaussians(means2d.astype(cam_dt, copy=False), conics,
                             depths.astype(cam_dt, copy=False), radii, comp)
    return out, ProjectionNumbaCache(*f64, cam, valid, bool(antialiased), quats.dtype)


# --------------------------------------------------------------------------- #
# Backward
# --------------------------------------------------------------------------- #

@njit(cache=True)
def _backward_chunk(c, ins, valid, cots, outs, partial, antialiased):
    """Mirror of project_backward + covariance_backward (ewa_projection.md 2.1-2.5, 1.1-1.3)
    for the kept rows; culled rows get 0. ``partial[c]`` collects chunk c's share of
    dviewmat: [dW (row-major, 9), dt_v (3)]."""
    means, quats, scales, view, cam = ins
    dm2, dcon, ddep, dcomp = cots
    dmeans, dquats, dscales, dcovars = outs
    fx, fy, eps2d = cam[_FX], cam[_FY], cam[_EPS2D]
    R, M, Sig = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    P, Sc, dSc = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    A, G, dM, dR = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    J, JS, t, dt = np.empty((2, 3)), np.empty((2, 3)), np.empty(3), np.empty(3)
    dS = np.empty((2, 2))
    for k in range(12):
        partial[c, k] = 0.0
    for g in range(c * CHUNK, min(means.shape[0], (c + 1) * CHUNK)):
        if not valid[g]:
            continue                                   # the outputs arrive zeroed
        # Recompute the forward of this Gaussian.
        wq, xq, yq, zq, norm = _covariance(quats, scales, g, R, M, Sig)
        _to_camera(means, g, view, Sig, t, P, Sc)
        tx, ty, clamped_x, clamped_y, c00, c01, c11 = _jacobian(cam, t, Sc, J, JS)
        s00, s01, s11 = c00 + eps2d, c01, c11 + eps2d
        det = s00 * s11 - s01 * s01
        ca, cb, cc = s11 / det, -s01 / det, s00 / det           # the conic

        # 2.1 conic -> dS = [[gc, -gb/2], [-gb/2, ga]] / det - (g . conic) D / det,
        # D = d det / dS = [[s11, -s01], [-s01, s00]]
        ga, gb, gc = dcon[g, 0], dcon[g, 1], dcon[g, 2]
        coef = (ga * ca + gb * cb + gc * cc) / det
        dS[0, 0] = gc / det - coef * s11
        dS[1, 1] = ga / det - coef * s00
        dS[0, 1] = -0.5 * gb / det + coef * s01
        # 2.2 compensation = sqrt(r), r = det C / det S: dS += dr (Dc - r D) / det
        if antialiased:
            comp = np.sqrt(max(0.0, (c00 * c11 - c01 * c01) / det))
            if comp > 0:
                k = 0.5 * dcomp[g] / comp / det
                r = comp * comp
                dS[0, 0] += k * (c11 - r * s11)
                dS[1, 1] += k * (c00 - r * s00)
                dS[0, 1] += k * (-c01 + r * s01)
        dS[1, 0] = dS[0, 1]

        # 2.3 dSigma_c = J^T dS J; dJ = dS J Sigma_c^T + dS^T J Sigma_c = 2 dS (J Sigma_c)
        for i in range(3):
            for j in range(3):
                dSc[i, j] = (J[0, i] * (dS[0, 0] * J[0, j] + dS[0, 1] * J[1, j])
                             + J[1, i] * (dS[1, 0] * J[0, j] + dS[1, 1] * J[1, j]))
        dJ00 = 2.0 * (dS[0, 0] * JS[0, 0] + dS[0, 1] * JS[1, 0])
        dJ02 = 2.0 * (dS[0, 0] * JS[0, 2] + dS[0, 1] * JS[1, 2])
        dJ11 = 2.0 * (dS[1, 0] * JS[0, 1] + dS[1, 1] * JS[1, 1])
        dJ12 = 2.0 * (dS[1, 0] * JS[0, 2] + dS[1, 1] * JS[1, 2])

        # 2.4 J and (u, v, depth) -> t = (x, y, z), with the clamp rule
        x, y, z = t[0], t[1], t[2]
        z2, z3 = z * z, z * z * z
        gu, gv = dm2[g, 0], dm2[g, 1]
        dx = fx / z * gu
        dy = fy / z * gv
        dz = -(fx * x * gu + fy * y * gv) / z2 + ddep[g]
        dz += -fx / z2 * dJ00 - fy / z2 * dJ11
        if clamped_x:               # J02 = -fx L / z: no x, but still z
            dz += fx * tx / z3 * dJ02
        else:
            dx += -fx / z2 * dJ02
            dz += 2.0 * fx * x / z3 * dJ02
        if clamped_y:
            dz += fy * ty / z3 * dJ12
        else:
            dy += -fy / z2 * dJ12
            dz += 2.0 * fy * y / z3 * dJ12
        dt[0], dt[1], dt[2] = dx, dy, dz

        # 2.5 world: dmu = W^T dt, dSigma = W^T dSigma_c W (= G, via A = dSigma_c W),
        # dW += dt mu^T + 2 dSigma_c P (P = W Sigma), dt_v += dt
        for j in range(3):
            dmeans[g, j] = view[0, j] * dx + view[1, j] * dy + view[2, j] * dz
            for i in range(3):
                A[i, j] = dSc[i, 0] * view[0, j] + dSc[i, 1] * view[1, j] + dSc[i, 2] * view[2, j]
        for i in range(3):
            for j in range(3):
                G[i, j] = view[0, i] * A[0, j] + view[1, i] * A[1, j] + view[2, i] * A[2, j]
                dcovars[g, i, j] = G[i, j]
                partial[c, 3 * i + j] += dt[i] * means[g, j] + 2.0 * (
                    dSc[i, 0] * P[0, j] + dSc[i, 1] * P[1, j] + dSc[i, 2] * P[2, j])
            partial[c, 9 + i] += dt[i]

        # 1.1 Sigma = M M^T: dM = (G + G^T) M = 2 G M; dR_ij = dM_ij s_j; ds_j = sum_i R_ij dM_ij
        for i in range(3):
            for j in range(3):
                dM[i, j] = 2.0 * (G[i, 0] * M[0, j] + G[i, 1] * M[1, j] + G[i, 2] * M[2, j])
        for j in range(3):
            dscales[g, j] = R[0, j] * dM[0, j] + R[1, j] * dM[1, j] + R[2, j] * dM[2, j]
            for i in range(3):
                dR[i, j] = dM[i, j] * scales[g, j]
        # 1.2 dR -> dq^ (the polynomial rule of covariance.quat_to_rotmat_backward)
        w, x, y, z = wq, xq, yq, zq
        dw = 2 * (x * (dR[2, 1] - dR[1, 2]) + y * (dR[0, 2] - dR[2, 0])
                  + z * (dR[1, 0] - dR[0, 1]))
        dqx = 2 * (y * (dR[0, 1] + dR[1, 0]) + z * (dR[0, 2] + dR[2, 0])
                   + w * (dR[2, 1] - dR[1, 2]) - 2 * x * (dR[1, 1] + dR[2, 2]))
        dqy = 2 * (x * (dR[0, 1] + dR[1, 0]) + z * (dR[1, 2] + dR[2, 1])
                   + w * (dR[0, 2] - dR[2, 0]) - 2 * y * (dR[0, 0] + dR[2, 2]))
        dqz = 2 * (x * (dR[0, 2] + dR[2, 0]) + y * (dR[1, 2] + dR[2, 1])
                   + w * (dR[1, 0] - dR[0, 1]) - 2 * z * (dR[0, 0] + dR[1, 1]))
        # 1.3 through q^ = q / max(|q|, eps): project out the radial part (linear below eps)
        if norm >= QUAT_NORM_EPS:
            radial = dw * w + dqx * x + dqy * y + dqz * z
            dquats[g, 0] = (dw - radial * w) / norm
            dquats[g, 1] = (dqx - radial * x) / norm
            dquats[g, 2] = (dqy - radial * y) / norm
            dquats[g, 3] = (dqz - radial * z) / norm
        else:
            dquats[g, 0], dquats[g, 1] = dw / QUAT_NORM_EPS, dqx / QUAT_NORM_EPS
            dquats[g, 2], dquats[g, 3] = dqy / QUAT_NORM_EPS, dqz / QUAT_NORM_EPS


@njit(cache=True, parallel=True)
def _backward_parallel(ins, valid, cots, outs, partial, antialiased):
    for c in prange(_num_chunks(ins[0].shape[0])):
        _backward_chunk(c, ins, valid, cots, outs, partial, antialiased)


@njit(cache=True)
def _backward_serial(ins, valid, cots, outs, partial, antialiased):
    for c in range(_num_chunks(ins[0].shape[0])):
        _backward_chunk(c, ins, valid, cots, outs, partial, antialiased)


def project_backward_numba(dprojected, cache: ProjectionNumbaCache) -> ProjectionGrads:
    """Cotangents of (means2d, conics, depths[, compensation]) -> ProjectionGrads.

    The twin of ``project_backward``: the same cotangent containers (missing -> 0,
    radii ignored, compensation only read when antialiased), the same gradients and
    dtypes (dquats in the quaternions' dtype, the rest float64).
    """
    c = cache
    n = c.means.shape[0]

    def cot(name, shape):
        return np.ascontiguousarray(_cotangent(dprojected, name, shape, np.float64))
    dm2, dcon, ddep = cot("means2d", (n, 2)), cot("conics", (n, 3)), cot("depths", (n,))
    dcomp = cot("compensation", (n,)) if c.antialiased else np.zeros(n)
    dmeans, dquats, dscales = np.zeros((n, 3)), np.zeros((n, 4)), np.zeros((n, 3))
    dcovars = np.zeros((n, 3, 3))
    partial = np.empty((_num_chunks(n), 12))
    driver = _backward_parallel if _use_threads(n) else _backward_serial
    driver((c.means, c.quats, c.scales, c.viewmat, c.cam), c.valid, (dm2, dcon, ddep, dcomp),
           (dmeans, dquats, dscales, dcovars), partial, c.antialiased)
    total = partial.sum(axis=0)
    dviewmat = np.zeros((4, 4))
    dviewmat[:3, :3] = total[:9].reshape(3, 3)
    dviewmat[:3, 3] = total[9:]
    return ProjectionGrads(dmeans, dquats.astype(c.quats_dtype, copy=False), dscales, dviewmat,
                           dcovars)


# --------------------------------------------------------------------------- #
# render()'s pre-cull
# --------------------------------------------------------------------------- #

@njit(cache=True)
def _candidates_chunk(c, means, scales, view, cam, ok):
    """projection.camera_candidates' test for Gaussians c * CHUNK ...: the same float64
    expressions in the same order (see its docstring for the bound)."""
    fx, fy, cx, cy = cam[_FX], cam[_FY], cam[_CX], cam[_CY]
    lx2, ly2 = max(cam[_LXN], cam[_LXP]) ** 2, max(cam[_LYN], cam[_LYP]) ** 2
    for g in range(c * CHUNK, min(means.shape[0], (c + 1) * CHUNK)):
        m0, m1, m2 = np.float64(means[g, 0]), np.float64(means[g, 1]), np.float64(means[g, 2])
        x = view[0, 0] * m0 + view[0, 1] * m1 + view[0, 2] * m2 + view[0, 3]
        y = view[1, 0] * m0 + view[1, 1] * m1 + view[1, 2] * m2 + view[1, 3]
        z = view[2, 0] * m0 + view[2, 1] * m1 + view[2, 2] * m2 + view[2, 3]
        ok[g] = False
        if not (z >= cam[_NEAR] * (1.0 - 1e-6) and z <= cam[_FAR] * (1.0 + 1e-6)):
            continue
        s_max = np.float64(max(abs(scales[g, 0]), abs(scales[g, 1]), abs(scales[g, 2])))
        rx = 1.01 * RADIUS_SIGMAS * np.sqrt((fx / z * s_max) ** 2 * (1 + lx2) + cam[_EPS2D]) + 2.0
        ry = 1.01 * RADIUS_SIGMAS * np.sqrt((fy / z * s_max) ** 2 * (1 + ly2) + cam[_EPS2D]) + 2.0
        u = fx * x / z + cx
        v = fy * y / z + cy
        ok[g] = u + rx > 0 and u - rx < cam[_W] and v + ry > 0 and v - ry < cam[_H]


@njit(cache=True, parallel=True)
def _candidates_parallel(means, scales, view, cam, ok):
    for c in prange(_num_chunks(means.shape[0])):
        _candidates_chunk(c, means, scales, view, cam, ok)


@njit(cache=True)
def _candidates_serial(means, scales, view, cam, ok):
    for c in range(_num_chunks(means.shape[0])):
        _candidates_chunk(c, means, scales, view, cam, ok)


def camera_candidates_numba(means, scales, viewmat, K, width: int, height: int, near: float,
                            far: float, eps2d: float = 0.3) -> np.ndarray:
    """The twin of ``projection.camera_candidates`` (the same indices) as one parallel pass.

    With the projection in Numba, the NumPy pre-cull became render()'s largest cost outside
    the compositor (~10 ms per camera for the (b) scene's 62,509 Gaussians, serial).
    """
    ok = np.empty(means.shape[0], np.bool_)
    driver = _candidates_parallel if _use_threads(means.shape[0]) else _candidates_serial
    driver(np.ascontiguousarray(means), np.ascontiguousarray(scales),
           np.ascontiguousarray(viewmat, dtype=np.float64),
           _camera_constants(viewmat, K, width, height, near, far, eps2d), ok)
    return np.flatnonzero(ok)
