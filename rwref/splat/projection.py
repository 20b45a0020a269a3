"""EWA projection of 3-D Gaussians into one pinhole camera (Eq. 3), gsplat-compatible.

Eq. 3   Sigma' = J W Sigma W^T J^T + eps2d I

Forward, per Gaussian n (the conventions of gsplat 1.5.3's fused projection,
DESIGN.md §4 "Splatting"):

1. Camera frame (OpenCV: x right, y down, z forward). ``viewmat`` is the
   row-major 4x4 world->camera matrix [[W, t_v], [0, 1]]:
       t = W mu + t_v,      Sigma_c = W Sigma W^T.
2. Pixel mean (pixel centres are at i + 0.5, so no half-pixel shift here):
       u = fx x / z + cx,   v = fy y / z + cy.
3. EWA Jacobian of (u, v) at t, with x/z and y/z clamped to the frustum
   enlarged by 30% of the half field of view (tan_fovx = 0.5 width / fx):
       x/z -> clip(x/z, -(cx/fx + 0.3 tan_fovx), (width - cx)/fx + 0.3 tan_fovx)
       tx = z * clip(x/z),  ty likewise,
       J = [[fx/z, 0, -fx tx/z^2], [0, fy/z, -fy ty/z^2]]          (2 x 3)
   The clamp only enters J (the mean u, v uses the unclamped x/z).
4. Sigma' = J Sigma_c J^T + eps2d I (the low-pass filter, 0.3 px^2 by default),
   det = Sigma'_00 Sigma'_11 - Sigma'_01 Sigma'_10,
   conic = [a, b, c] = [Sigma'_11, -(Sigma'_01 + Sigma'_10)/2, Sigma'_00] / det,
   i.e. the inverse [[a, b], [b, c]] of Sigma'.
5. radius_k = ceil(3.33 sqrt(Sigma'_kk)) for k = x, y (an axis-aligned box).
6. compensation = sqrt(max(0, det(Sigma' - eps2d I) / det(Sigma'))) when
   ``antialiased`` (gsplat's "antialiased" mode multiplies opacities by it),
   otherwise 1.

Culling (radii = 0 on both axes; every output and every gradient of that row
is 0): z < near or z > far; det <= 0 or a non-positive diagonal of Sigma'
(only possible with a non-PSD ``covars=`` input or a negative eps2d); a box
entirely off the image: u + r_x <= 0 or u - r_x >= width or v + r_y <= 0 or
v - r_y >= height. (gsplat leaves culled rows of means2d/conics/depths
unwritten; we write 0 so that the values are defined.) Before projecting, render()
keeps per camera only a cheap superset of the Gaussians this culling keeps
(:func:`camera_candidates`), which gives the same result for less work.

Non-differentiable points (tests keep a margin from them):
* the clamp boundary x/z = lim (a kink of J; on the boundary itself we use the
  unclamped branch, as gsplat's backward does),
* the near/far planes, the det <= 0 cut and the off-image cut (jumps: the
  Gaussian appears or vanishes),
* the ceil of the radius (radii are integers with no gradient; they only
  matter through the off-image cut),
* the compensation at det(Sigma' - eps2d I) = 0 (sqrt of max(0, .)).

Backward: derived in docs/derivations/ewa_projection.md, section 2. In short,
conic -> dSigma' (inverse of a 2x2), Sigma' -> (dJ, dSigma_c), J -> dt with the
clamp rule (clamped: d(tx)/dx = 0 but J_02 = -fx L / z still depends on z,
dJ_02/dz = fx tx / z^3; unclamped: dJ_02/dx = -fx/z^2, dJ_02/dz = 2 fx x/z^3),
(u, v, depth) -> dt, then t, Sigma_c -> (dmu, dSigma, dW, dt_v) and Sigma ->
(dquats, dscales) through :func:`rwref.splat.covariance.covariance_backward`.
K, width, height, near, far and eps2d are constants (no gradient, as in gsplat).

Shapes: means (N, 3), quats (N, 4) (w, x, y, z), scales (N, 3), viewmat (4, 4),
K (3, 3) (only fx = K[0,0], fy = K[1,1], cx = K[0,2], cy = K[1,2] are read) ->
means2d (N, 2), conics (N, 3), depths (N,), radii (N, 2) int32, compensation (N,).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array, check_shape
from .covariance import CovarianceCache, covariance_backward, covariance_forward

__all__ = ["RADIUS_SIGMAS", "CLAMP_MARGIN", "ProjectedGaussians", "ProjectedCotangents",
           "ProjectionCache", "ProjectionGrads", "project_forward", "project_backward",
           "clamp_limits", "camera_candidates"]

RADIUS_SIGMAS = 3.33     # the box half-width in standard deviations (gsplat's "extend")
CLAMP_MARGIN = 0.3       # the clamp allows 30% of tan_fov beyond the image border


class ProjectedGaussians(NamedTuple):
    means2d: np.ndarray       # (N, 2) pixel coordinates (u, v)
    conics: np.ndarray        # (N, 3) [a, b, c] of the inverse 2x2 [[a, b], [b, c]]
    depths: np.ndarray        # (N,) camera z
    radii: np.ndarray         # (N, 2) int32 box half-sizes; 0 means culled
    compensation: np.ndarray  # (N,) 1 unless antialiased


class ProjectedCotangents(NamedTuple):
    """What :func:`project_backward` takes (a ProjectedGaussians or a dict also works)."""
    dmeans2d: np.ndarray | None = None
    dconics: np.ndarray | None = None
    ddepths: np.ndarray | None = None
    dcompensation: np.ndarray | None = None


class ProjectionCache(NamedTuple):
    means: np.ndarray          # (N, 3) world means
    covars: np.ndarray         # (N, 3, 3) world covariances (Eq. 2 or given)
    cov_cache: CovarianceCache | None   # None when covars were given
    viewmat: np.ndarray        # (4, 4)
    fx: float
    fy: float
    means_cam: np.ndarray      # (N, 3) t = W mu + t_v
    covars_cam: np.ndarray     # (N, 3, 3) W Sigma W^T
    z: np.ndarray              # (N,) camera z, replaced by 1 on depth-culled rows (no 1/0)
    tx: np.ndarray             # (N,) z * clip(x/z)
    ty: np.ndarray             # (N,)
    clamped_x: np.ndarray      # (N,) bool: x/z outside the clamp range
    clamped_y: np.ndarray      # (N,) bool
    J: np.ndarray              # (N, 2, 3), 0 on culled rows
    covars2d: np.ndarray       # (N, 2, 2) J Sigma_c J^T (before the low-pass), 0 on culled rows
    covars2d_blur: np.ndarray  # (N, 2, 2) Sigma' = covars2d + eps2d I, 0 on culled rows
    det: np.ndarray            # (N,) det Sigma', 1 on culled rows
    conics: np.ndarray         # (N, 3)
    compensation: np.ndarray   # (N,)
    valid: np.ndarray          # (N,) bool, radii > 0
    antialiased: bool
    has_quats: bool


class ProjectionGrads(NamedTuple):
    dmeans: np.ndarray          # (N, 3)
    dquats: np.ndarray | None   # (N, 4); None when covars were given
    dscales: np.ndarray | None  # (N, 3); None when covars were given
    dviewmat: np.ndarray        # (4, 4); the bottom row is unused, so 0
    dcovars: np.ndarray         # (N, 3, 3) dL/dSigma (world), full-matrix gradient


def clamp_limits(K: np.ndarray, width: int, height: int):
    """gsplat's clamp range of x/z and y/z: (lim_x_neg, lim_x_pos, lim_y_neg, lim_y_pos).

    x/z is clipped to [-lim_x_neg, lim_x_pos] with
    lim_x_neg = cx/fx + 0.3 tan_fovx, lim_x_pos = (width - cx)/fx + 0.3 tan_fovx,
    tan_fovx = 0.5 width / fx; likewise y with fy, cy, height.
    """
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    tan_fovx = 0.5 * width / fx
    tan_fovy = 0.5 * height / fy
    return (cx / fx + CLAMP_MARGIN * tan_fovx, (width - cx) / fx + CLAMP_MARGIN * tan_fovx,
            cy / fy + CLAMP_MARGIN * tan_fovy, (height - cy) / fy + CLAMP_MARGIN * tan_fovy)


def camera_candidates(means, scales, viewmat, K, width: int, height: int, near: float,
                      far: float, eps2d: float = 0.3) -> np.ndarray:
    """Indices of the Gaussians that :func:`project_forward` might keep: a cheap superset.

    A ring of cameras sees each Gaussian from one or two cameras, so projecting
    everything into every camera wastes most of the work. A Gaussian is
    certainly culled by the projection if its camera z is outside [near, far]
    (with a 1e-6 relative margin), or if even an upper bound of its box misses
    the image. The bound: Sigma'_00 = j^T Sigma_c j + eps2d with j the first
    row of the EWA Jacobian, |j|^2 <= (fx/z)^2 (1 + L^2) (L = the larger clamp
    limit of x/z), and j^T Sigma_c j <= |j|^2 max(scale)^2; the radius is then
    at most 3.33 sqrt(.) + 1 px (the ceil), to which we add 1 % and 2 px.
    Projecting only these rows gives exactly the same result (the projection is
    per Gaussian); the others get zero gradient, as culled rows do.
    """
    cam = means @ viewmat[:3, :3].T + viewmat[:3, 3]
    z = cam[:, 2]
    ok = (z >= near * (1.0 - 1e-6)) & (z <= far * (1.0 + 1e-6))
    zs = np.where(ok, z, 1.0)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    lxn, lxp, lyn, lyp = clamp_limits(K, width, height)
    s_max = np.abs(scales).max(axis=1) if scales.shape[0] else np.zeros(0)
    rx = 1.01 * RADIUS_SIGMAS * np.sqrt((fx / zs * s_max) ** 2 * (1 + max(lxn, lxp) ** 2)
                                        + eps2d) + 2.0
    ry = 1.01 * RADIUS_SIGMAS * np.sqrt((fy / zs * s_max) ** 2 * (1 + max(lyn, lyp) ** 2)
                                        + eps2d) + 2.0
    u = fx * cam[:, 0] / zs + cx
    v = fy * cam[:, 1] / zs + cy
    ok &= (u + rx > 0) & (u - rx < width) & (v + ry > 0) & (v - ry < height)
    return np.flatnonzero(ok)


def _check_camera(viewmat, K, width, height, near, far, eps2d):
    check_array("viewmat", viewmat, (4, 4))
    check_array("K", K, (3, 3))
    for name, val in (("width", width), ("height", height)):
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val <= 0:
            raise ValueError(f"{name}: expected a positive int, got {val!r}")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"K: focal lengths must be positive, got fx={K[0, 0]!r}, fy={K[1, 1]!r}")
    if not (np.isfinite(near) and near > 0):
        raise ValueError(f"near: expected a finite value > 0, got {near!r}")
    if not (far > near):
        raise ValueError(f"far: expected far > near={near!r}, got {far!r}")
    if not np.isfinite(eps2d):
        raise ValueError(f"eps2d: expected a finite value, got {eps2d!r}")


def project_forward(means, quats, scales, viewmat, K, width, height, near=0.01, far=1e10,
                    eps2d=0.3, antialiased=False, covars=None):
    """Eq. 3 for N Gaussians in one camera -> (ProjectedGaussians, ProjectionCache).

    means (N, 3) world; quats (N, 4) (w, x, y, z) and scales (N, 3), or
    ``covars`` (N, 3, 3) world covariances instead (then quats/scales may be
    None and are ignored); viewmat (4, 4) world->camera (OpenCV); K (3, 3);
    width, height in pixels. See the module docstring for every step, the
    culling rules and the non-differentiable points.
    """
    dims = check_array("means", means, ("N", 3))
    if covars is None:
        if quats is None or scales is None:
            raise ValueError("project_forward: pass quats and scales, or covars")
        check_array("quats", quats, ("N", 4), dims)
        check_array("scales", scales, ("N", 3), dims)
        covars, cov_cache = covariance_forward(quats, scales)
    else:
        check_array("covars", covars, ("N", 3, 3), dims)
        cov_cache = None
    _check_camera(viewmat, K, width, height, near, far, eps2d)
    n = means.shape[0]
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])

    # 1. world -> camera
    Wv, tv = viewmat[:3, :3], viewmat[:3, 3]
    means_cam = means @ Wv.T + tv
    covars_cam = Wv @ covars @ Wv.T
    x, y, z_raw = means_cam[:, 0], means_cam[:, 1], means_cam[:, 2]
    in_depth = (z_raw >= near) & (z_raw <= far)
    z = np.where(in_depth, z_raw, 1.0)          # no division by ~0 on rows culled anyway

    # 2. pixel mean (unclamped)
    xz, yz = x / z, y / z
    means2d = np.stack([fx * xz + cx, fy * yz + cy], axis=-1)

    # 3. clamped EWA Jacobian
    lim_x_neg, lim_x_pos, lim_y_neg, lim_y_pos = clamp_limits(K, width, height)
    clamped_x = (xz < -lim_x_neg) | (xz > lim_x_pos)
    clamped_y = (yz < -lim_y_neg) | (yz > lim_y_pos)
    tx = z * np.clip(xz, -lim_x_neg, lim_x_pos)
    ty = z * np.clip(yz, -lim_y_neg, lim_y_pos)
    J = np.zeros((n, 2, 3), dtype=means.dtype)
    J[:, 0, 0] = fx / z
    J[:, 1, 1] = fy / z
    J[:, 0, 2] = -fx * tx / (z * z)
    J[:, 1, 2] = -fy * ty / (z * z)

    # 4. Sigma' and its inverse
    covars2d = J @ covars_cam @ np.swapaxes(J, 1, 2)
    blur = covars2d + eps2d * np.eye(2)
    s00, s01, s10, s11 = blur[:, 0, 0], blur[:, 0, 1], blur[:, 1, 0], blur[:, 1, 1]
    det = s00 * s11 - s01 * s10
    valid = in_depth & (det > 0) & (s00 > 0) & (s11 > 0)
    det = np.where(valid, det, 1.0)

    # 5. radii (3.33 sigma per axis) and the off-image cut
    radii = np.zeros((n, 2), dtype=np.int32)
    rx = np.ceil(RADIUS_SIGMAS * np.sqrt(np.where(valid, s00, 0.0)))
    ry = np.ceil(RADIUS_SIGMAS * np.sqrt(np.where(valid, s11, 0.0)))
    u, v = means2d[:, 0], means2d[:, 1]
    off_image = (u + rx <= 0) | (u - rx >= width) | (v + ry <= 0) | (v - ry >= height)
    valid &= ~off_image & (rx > 0) & (ry > 0)
    radii[valid, 0] = rx[valid]
    radii[valid, 1] = ry[valid]

    # 6. conics, compensation; culled rows are 0
    conics = np.stack([s11, -0.5 * (s01 + s10), s00], axis=-1) / det[:, None]
    if antialiased:
        det_orig = (covars2d[:, 0, 0] * covars2d[:, 1, 1]
                    - covars2d[:, 0, 1] * covars2d[:, 1, 0])
        compensation = np.sqrt(np.maximum(0.0, det_orig / det))
        compensation = np.where(valid, compensation, 0.0)
    else:
        compensation = np.ones(n, dtype=means.dtype)
    keep = valid[:, None]
    means2d = np.where(keep, means2d, 0.0)
    conics = np.where(keep, conics, 0.0)
    depths = np.where(valid, z_raw, 0.0)
    J = np.where(keep[:, :, None], J, 0.0)
    covars2d = np.where(keep[:, :, None], covars2d, 0.0)
    blur = np.where(keep[:, :, None], blur, 0.0)
    det = np.where(valid, det, 1.0)

    out = ProjectedGaussians(means2d, conics, depths, radii, compensation)
    cache = ProjectionCache(means, covars, cov_cache, viewmat, fx, fy, means_cam, covars_cam, z,
                            tx, ty, clamped_x, clamped_y, J, covars2d, blur, det, conics,
                            compensation, valid, bool(antialiased), cov_cache is not None)
    return out, cache


def _cotangent(dprojected, name: str, shape, dtype):
    """Read the cotangent of output ``name`` from a ProjectedCotangents,
    ProjectedGaussians or dict (keys ``name`` or ``d<name>``); absent -> 0."""
    if isinstance(dprojected, dict):
        val = dprojected.get("d" + name, dprojected.get(name))
    else:
        val = getattr(dprojected, "d" + name, None)
        if val is None:
            val = getattr(dprojected, name, None)
    if val is None:
        return np.zeros(shape, dtype)
    check_shape("d" + name, val, shape)
    return np.asarray(val, dtype=np.float64)


def project_backward(dprojected, cache: ProjectionCache) -> ProjectionGrads:
    """Cotangents of (means2d, conics, depths[, compensation]) -> ProjectionGrads.

    ``dprojected`` is a :class:`ProjectedCotangents` (fields dmeans2d, dconics,
    ddepths, dcompensation), a :class:`ProjectedGaussians` whose fields hold the
    cotangents, or a dict with those keys; missing entries count as 0. The
    cotangent of ``radii`` is ignored (integers), so is that of
    ``compensation`` unless the forward ran with ``antialiased=True``. Culled
    rows get zero gradients.
    """
    c = cache
    n = c.means.shape[0]
    dm2 = _cotangent(dprojected, "means2d", (n, 2), c.means.dtype)
    dcon = _cotangent(dprojected, "conics", (n, 3), c.means.dtype)
    ddep = _cotangent(dprojected, "depths", (n,), c.means.dtype)
    valid = c.valid
    dm2 = np.where(valid[:, None], dm2, 0.0)
    dcon = np.where(valid[:, None], dcon, 0.0)
    ddep = np.where(valid, ddep, 0.0)

    # conic = [S11, -(S01 + S10)/2, S00] / det  ->  dSigma' (full 2x2)
    S = c.covars2d_blur
    det = c.det
    ga, gb, gc = dcon[:, 0], dcon[:, 1], dcon[:, 2]
    ddet_dS = np.stack([np.stack([S[:, 1, 1], -S[:, 1, 0]], -1),
                        np.stack([-S[:, 0, 1], S[:, 0, 0]], -1)], axis=1)
    coef = (ga * c.conics[:, 0] + gb * c.conics[:, 1] + gc * c.conics[:, 2]) / det
    dS = np.zeros_like(S)
    dS[:, 0, 0] = gc / det
    dS[:, 1, 1] = ga / det
    dS[:, 0, 1] = dS[:, 1, 0] = -0.5 * gb / det
    dS -= coef[:, None, None] * ddet_dS

    if c.antialiased:
        # comp = sqrt(r), r = det(C) / det(C + eps I); d r/dC = (adj^T(C) - r adj^T(S)) / det
        dcomp = _cotangent(dprojected, "compensation", (n,), c.means.dtype)
        C = c.covars2d
        comp = c.compensation
        live = valid & (comp > 0)
        dr = np.where(live, 0.5 * dcomp / np.where(live, comp, 1.0), 0.0)
        ddet_dC = np.stack([np.stack([C[:, 1, 1], -C[:, 1, 0]], -1),
                            np.stack([-C[:, 0, 1], C[:, 0, 0]], -1)], axis=1)
        r = comp * comp
        dS += (dr / det)[:, None, None] * (ddet_dC - r[:, None, None] * ddet_dS)

    # Sigma' = J Sigma_c J^T + eps I  ->  dSigma_c, dJ
    J, Sc = c.J, c.covars_cam
    JT = np.swapaxes(J, 1, 2)
    dSc = JT @ dS @ J
    dJ = dS @ J @ np.swapaxes(Sc, 1, 2) + np.swapaxes(dS, 1, 2) @ J @ Sc

    # J and (u, v, depth) -> camera-space mean t = (x, y, z)
    fx, fy, z = c.fx, c.fy, c.z
    x, y = c.means_cam[:, 0], c.means_cam[:, 1]
    z2, z3 = z * z, z * z * z
    dx = fx / z * dm2[:, 0]
    dy = fy / z * dm2[:, 1]
    dz = -(fx * x * dm2[:, 0] + fy * y * dm2[:, 1]) / z2 + ddep
    dz += -fx / z2 * dJ[:, 0, 0] - fy / z2 * dJ[:, 1, 1]
    # J_02 = -fx tx / z^2: unclamped tx = x; clamped tx = z L, so J_02 = -fx L / z.
    dx += np.where(c.clamped_x, 0.0, -fx / z2 * dJ[:, 0, 2])
    dz += np.where(c.clamped_x, fx * c.tx / z3, 2.0 * fx * x / z3) * dJ[:, 0, 2]
    dy += np.where(c.clamped_y, 0.0, -fy / z2 * dJ[:, 1, 2])
    dz += np.where(c.clamped_y, fy * c.ty / z3, 2.0 * fy * y / z3) * dJ[:, 1, 2]
    dmeans_cam = np.stack([dx, dy, dz], axis=-1)
    dmeans_cam = np.where(valid[:, None], dmeans_cam, 0.0)

    # t = W mu + t_v,  Sigma_c = W Sigma W^T
    Wv = c.viewmat[:3, :3]
    dmeans = dmeans_cam @ Wv
    dcovars = Wv.T @ dSc @ Wv
    dW = dmeans_cam.T @ c.means
    dW += np.sum(dSc @ Wv @ np.swapaxes(c.covars, 1, 2) + np.swapaxes(dSc, 1, 2) @ Wv @ c.covars,
                 axis=0)
    dviewmat = np.zeros((4, 4), dtype=np.float64)
    dviewmat[:3, :3] = dW
    dviewmat[:3, 3] = dmeans_cam.sum(axis=0)

    if c.has_quats:
        g = covariance_backward(dcovars, c.cov_cache)
        dquats, dscales = g.dquats, g.dscales
    else:
        dquats = dscales = None
    return ProjectionGrads(dmeans, dquats, dscales, dviewmat, dcovars)
