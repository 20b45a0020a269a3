"""Reference cases for Eq. 1-3: "covariance" (Eq. 1, 2) and "projection" (Eq. 3).

Both use N = 6 Gaussians in float64. The projection case uses one fixed camera
(:data:`CAMERA_K`, :data:`CAMERA_VIEWMAT`, 64 x 48 px). Its six Gaussians are
four ordinary ones, one whose x/z lies beyond gsplat's clamp but whose box
still reaches the image (so the clamped Jacobian and its z-term show up in the
gradients), and one behind the camera (culled: radii 0, every output and
gradient row 0). A cross-checker reproduces every key; docs/crosscheck.md
explains how. Intermediates are 0 on culled rows, except R, covars, means_cam
and covars_cam, which do not depend on the culling.
"""

from __future__ import annotations

import numpy as np

from ..splat.covariance import (covariance_backward, covariance_forward, gaussian_backward,
                                    gaussian_forward, quat_to_rotmat_forward)
from ..splat.projection import (ProjectedCotangents, clamp_limits, project_backward,
                                    project_forward)

from .registry import case_arrays, register

__all__ = ["CAMERA_K", "CAMERA_VIEWMAT", "CAMERA_WIDTH", "CAMERA_HEIGHT", "camera_to_world",
           "random_scene"]

CAMERA_WIDTH, CAMERA_HEIGHT = 64, 48
# fx != fy and an off-centre principal point, so a swapped axis shows up.
CAMERA_K = np.array([[58.0, 0.0, 33.0],
                     [0.0, 54.0, 22.0],
                     [0.0, 0.0, 1.0]])


def _rotation_from_wxyz(q) -> np.ndarray:
    R, _ = quat_to_rotmat_forward(np.asarray([q], dtype=np.float64))
    return R[0]


# world -> camera: a small rotation (not axis-aligned) and a translation.
CAMERA_VIEWMAT = np.eye(4)
CAMERA_VIEWMAT[:3, :3] = _rotation_from_wxyz([0.96, 0.12, -0.2, 0.15])
CAMERA_VIEWMAT[:3, 3] = [0.3, -0.2, 1.5]


def camera_to_world(means_cam: np.ndarray, viewmat: np.ndarray) -> np.ndarray:
    """World points whose camera coordinates are ``means_cam`` (N, 3): mu = W^T (t - t_v)."""
    Wv, tv = viewmat[:3, :3], viewmat[:3, 3]
    return (means_cam - tv) @ Wv   # row form of W^T (t - t_v); W is orthonormal


def random_scene(rng: np.random.Generator, n: int, K=CAMERA_K, width=CAMERA_WIDTH,
                 height=CAMERA_HEIGHT, viewmat=CAMERA_VIEWMAT, frac: float = 0.7,
                 z_range=(2.0, 6.0), scale_range=(0.05, 0.4)):
    """n Gaussians well inside the view: (means (n, 3) world, quats (n, 4), scales (n, 3)).

    x/z and y/z are drawn within ``frac`` of the visible range around the
    principal point, so every box is on the image and far from the clamp
    (frac < 1 < 1.3); z in ``z_range``, quaternions standard normal (not unit).
    """
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    z = rng.uniform(*z_range, n)
    u = cx + frac * rng.uniform(-1, 1, n) * min(cx, width - cx)
    v = cy + frac * rng.uniform(-1, 1, n) * min(cy, height - cy)
    means_cam = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], axis=-1)
    quats = rng.standard_normal((n, 4))
    scales = rng.uniform(*scale_range, (n, 3))
    return camera_to_world(means_cam, viewmat), quats, scales


@register("covariance", eqs=[1, 2], seed=201)
def covariance_case(rng):
    """Eq. 1-2: R(q/|q|), Sigma = R S S^T R^T and G(x) for 6 Gaussians, with all gradients."""
    n = 6
    quats = rng.standard_normal((n, 4)) * rng.uniform(0.5, 2.0, (n, 1))   # not unit norm
    scales = rng.uniform(0.1, 1.0, (n, 3))
    covars, cache = covariance_forward(quats, scales)
    dcovars = rng.standard_normal((n, 3, 3))     # full, non-symmetric cotangent
    g = covariance_backward(dcovars, cache)
    # Eq. 1 at one point per Gaussian, about one standard deviation away.
    means = rng.standard_normal((n, 3))
    points = means + np.einsum("nij,nj->ni", cache.M, rng.standard_normal((n, 3)))
    values, gcache = gaussian_forward(points, means, covars)
    dvalues = rng.standard_normal(n)
    gg = gaussian_backward(dvalues, gcache)
    return case_arrays(
        # Eq. 1 is evaluated with gaussian_covars (the same values as output.covars) taken
        # as a given input, so its gradients are those of sum(G * cotangent.gaussian) alone.
        inputs={"quats": quats, "scales": scales, "points": points, "means": means,
                "gaussian_covars": covars.copy()},
        cotangents={"covars": dcovars, "gaussian": dvalues},
        intermediates=[("quats_normalized", cache.quat_cache.quats_normalized),
                       ("R", cache.R)],
        outputs={"covars": covars, "gaussian": values},
        grad_inputs={"quats": g.dquats, "scales": g.dscales, "points": gg.dx,
                     "means": gg.dmeans, "gaussian_covars": gg.dcovars})


def projection_scene(rng: np.random.Generator):
    """The six Gaussians of the "projection" case (means, quats, scales)."""
    K, W, H = CAMERA_K, CAMERA_WIDTH, CAMERA_HEIGHT
    means, quats, scales = random_scene(rng, 6, scale_range=(0.05, 0.3))
    means_cam = means @ CAMERA_VIEWMAT[:3, :3].T + CAMERA_VIEWMAT[:3, 3]
    # Gaussian 4: x/z 0.08 beyond the clamp (u about 14 px right of the image),
    # large enough (scale 0.4 at z = 3) that its 3.33-sigma box still reaches it.
    _, lim_x_pos, _, _ = clamp_limits(K, W, H)
    means_cam[4] = [(lim_x_pos + 0.08) * 3.0, 0.1, 3.0]
    scales[4] = [0.4, 0.35, 0.45]
    # Gaussian 5: behind the camera (culled).
    means_cam[5] = [0.2, -0.1, -2.0]
    return camera_to_world(means_cam, CAMERA_VIEWMAT), quats, scales


@register("projection", eqs=[3], seed=301)
def projection_case(rng):
    """Eq. 3: EWA projection of 6 Gaussians (one clamped, one culled), with all gradients."""
    K, W, H = CAMERA_K, CAMERA_WIDTH, CAMERA_HEIGHT
    near, far, eps2d = 0.01, 1e10, 0.3
    means, quats, scales = projection_scene(rng)
    out, cache = project_forward(means, quats, scales, CAMERA_VIEWMAT, K, W, H, near=near,
                                 far=far, eps2d=eps2d)
    n = means.shape[0]
    cot = ProjectedCotangents(dmeans2d=rng.standard_normal((n, 2)),
                              dconics=rng.standard_normal((n, 3)),
                              ddepths=rng.standard_normal(n))
    g = project_backward(cot, cache)
    scalar = lambda v: np.array(float(v))  # noqa: E731  (0-d float64 arrays for the .npz)
    return case_arrays(
        inputs={"means": means, "quats": quats, "scales": scales,
                "viewmat": CAMERA_VIEWMAT.copy(), "K": K.copy(), "width": scalar(W),
                "height": scalar(H), "near": scalar(near), "far": scalar(far),
                "eps2d": scalar(eps2d)},
        cotangents={"means2d": cot.dmeans2d, "conics": cot.dconics, "depths": cot.ddepths},
        intermediates=[("R", cache.cov_cache.R), ("covars", cache.covars),
                       ("means_cam", cache.means_cam), ("covars_cam", cache.covars_cam),
                       ("J", cache.J), ("covars2d", cache.covars2d),
                       ("covars2d_blur", cache.covars2d_blur)],
        outputs={"means2d": out.means2d, "conics": out.conics, "depths": out.depths,
                 "radii": out.radii.astype(np.float64)},
        grad_inputs={"means": g.dmeans, "quats": g.dquats, "scales": g.dscales,
                     "viewmat": g.dviewmat})
