"""Eq. 3: EWA projection, gsplat conventions, hand-derived backward."""

import warnings

import numpy as np
import pytest

from rwref.nn.gradcheck import assert_gradcheck
from rwref.reference.cases_splat_projection import (CAMERA_HEIGHT, CAMERA_K, CAMERA_VIEWMAT,
                                                    CAMERA_WIDTH, camera_to_world, random_scene)
from rwref.splat.covariance import covariance_backward, covariance_forward
from rwref.splat.projection import (ProjectedCotangents, ProjectedGaussians, clamp_limits,
                                    project_backward, project_forward)

K, W, H, VIEW = CAMERA_K, CAMERA_WIDTH, CAMERA_HEIGHT, CAMERA_VIEWMAT


def projector(antialiased=False, project=project_forward, **kw):
    """forward for the gradcheck: the differentiable outputs only (radii are integers).
    ``project``: the reference, or its Numba twin (test_projection_numba.py)."""
    def forward(means, quats, scales, viewmat):
        out, cache = project(means, quats, scales, viewmat, K, W, H,
                             antialiased=antialiased, **kw)
        d = {"means2d": out.means2d, "conics": out.conics, "depths": out.depths}
        if antialiased:
            d["compensation"] = out.compensation
        return d, cache
    return forward


def assert_margins(means, quats, scales, min_clamp_gap=0.05):
    """The scene keeps away from the non-differentiable points of the docstring."""
    out, cache = project_forward(means, quats, scales, VIEW, K, W, H)
    assert np.all(cache.valid), "every Gaussian should be kept"
    lxn, lxp, lyn, lyp = clamp_limits(K, W, H)
    xz = cache.means_cam[:, 0] / cache.means_cam[:, 2]
    yz = cache.means_cam[:, 1] / cache.means_cam[:, 2]
    gaps = np.concatenate([np.abs(xz + lxn), np.abs(xz - lxp), np.abs(yz + lyn),
                           np.abs(yz - lyp)])
    assert gaps.min() > min_clamp_gap
    u, v = out.means2d.T
    r = out.radii
    # the box test is far from flipping under a 1e-5 perturbation
    assert np.all(u + r[:, 0] > 1) and np.all(u - r[:, 0] < W - 1)
    assert np.all(v + r[:, 1] > 1) and np.all(v - r[:, 1] < H - 1)
    return out, cache


def pinhole(f=50.0, fy=None, cx=32.0, cy=24.0):
    return np.array([[f, 0.0, cx], [0.0, f if fy is None else fy, cy], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------- #
# hand-computed cases
# --------------------------------------------------------------------------- #

def test_optical_axis_projects_to_principal_point():
    Kc = pinhole(f=60.0, cx=30.25, cy=17.5)
    means = np.array([[0.0, 0.0, 4.0]])
    out, _ = project_forward(means, np.array([[1.0, 0, 0, 0]]), np.full((1, 3), 0.2), np.eye(4),
                             Kc, 64, 48)
    # u = fx x/z + cx exactly: no half-pixel shift (pixel centres are at i + 0.5)
    np.testing.assert_allclose(out.means2d, [[30.25, 17.5]], atol=1e-14)
    np.testing.assert_allclose(out.depths, [4.0])


def test_pixel_mean_formula_off_axis():
    Kc = pinhole(f=50.0, fy=40.0, cx=30.0, cy=20.0)
    out, _ = project_forward(np.array([[0.5, -0.25, 2.0]]), np.array([[1.0, 0, 0, 0]]),
                             np.full((1, 3), 0.1), np.eye(4), Kc, 64, 48)
    np.testing.assert_allclose(out.means2d, [[50 * 0.25 + 30, 40 * -0.125 + 20]], atol=1e-13)


@pytest.mark.parametrize("z", [2.0, 5.0])
def test_isotropic_gaussian_on_axis(z):
    f, s = 50.0, 0.3
    out, cache = project_forward(np.array([[0.0, 0.0, z]]), np.array([[0.7, 0.1, -0.5, 0.2]]),
                                 np.full((1, 3), s), np.eye(4), pinhole(f), 64, 48)
    var = (f * s / z) ** 2 + 0.3      # Sigma' = (f s / z)^2 + eps2d on the diagonal
    np.testing.assert_allclose(cache.covars2d_blur[0], var * np.eye(2), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(out.conics, [[1 / var, 0.0, 1 / var]], rtol=1e-13, atol=1e-15)
    r = np.ceil(3.33 * np.sqrt(var))
    np.testing.assert_array_equal(out.radii, [[r, r]])
    assert out.radii.dtype == np.int32
    np.testing.assert_array_equal(out.compensation, [1.0])


def test_antialiased_compensation_isotropic():
    f, s, z = 50.0, 0.05, 4.0
    out, _ = project_forward(np.array([[0.0, 0.0, z]]), np.array([[1.0, 0, 0, 0]]),
                             np.full((1, 3), s), np.eye(4), pinhole(f), 64, 48, antialiased=True)
    v0 = (f * s / z) ** 2
    # sqrt(det(Sigma) / det(Sigma + 0.3 I)) = v0 / (v0 + 0.3) for an isotropic Sigma
    np.testing.assert_allclose(out.compensation, [v0 / (v0 + 0.3)], rtol=1e-13)


def test_radius_is_per_axis_of_the_diagonal():
    # Elongated along camera x: r_x != r_y, each ceil(3.33 sqrt(Sigma'_kk)). The
    # original 3DGS rule (one radius from 3 sqrt(lambda_max)) would fail this.
    c = np.cos(0.3), np.sin(0.3)
    out, cache = project_forward(np.array([[0.1, 0.0, 3.0]]), np.array([[c[0], 0, 0, c[1]]]),
                                 np.array([[0.6, 0.1, 0.1]]), np.eye(4), pinhole(), 64, 48)
    S = cache.covars2d_blur[0]
    expect = np.ceil(3.33 * np.sqrt(np.diag(S)))
    np.testing.assert_array_equal(out.radii[0], expect)
    assert out.radii[0, 0] != out.radii[0, 1]
    assert out.radii[0, 0] != np.ceil(3.0 * np.sqrt(np.linalg.eigvalsh(S).max()))


def test_depth_is_camera_z_not_distance():
    out, _ = project_forward(np.array([[1.0, 0.5, 3.0]]), np.array([[1.0, 0, 0, 0]]),
                             np.full((1, 3), 0.3), np.eye(4), pinhole(), 64, 48)
    np.testing.assert_allclose(out.depths, [3.0])


def test_viewmat_moves_the_world_into_the_camera(rng):
    means, quats, scales = random_scene(rng, 5)
    out, cache = project_forward(means, quats, scales, VIEW, K, W, H)
    cam = (VIEW[:3, :3] @ means.T).T + VIEW[:3, 3]
    np.testing.assert_allclose(cache.means_cam, cam, atol=1e-14)
    np.testing.assert_allclose(out.depths, cam[:, 2], atol=1e-14)


# --------------------------------------------------------------------------- #
# gradients
# --------------------------------------------------------------------------- #

@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_gradcheck_random_scenes(seed):
    rng = np.random.default_rng(seed)
    means, quats, scales = random_scene(rng, 6)
    assert_margins(means, quats, scales)
    assert_gradcheck(projector(), project_backward,
                     dict(means=means, quats=quats, scales=scales, viewmat=VIEW.copy()), rng=rng)


@pytest.mark.parametrize("seed", [4, 5])
def test_gradcheck_antialiased(seed):
    rng = np.random.default_rng(seed)
    means, quats, scales = random_scene(rng, 5, scale_range=(0.02, 0.2))
    assert_margins(means, quats, scales)
    assert_gradcheck(projector(antialiased=True), project_backward,
                     dict(means=means, quats=quats, scales=scales, viewmat=VIEW.copy()), rng=rng)


def test_gradcheck_precomputed_covars_and_the_chain(rng):
    means, quats, scales = random_scene(rng, 5)
    covars, cov_cache = covariance_forward(quats, scales)

    def forward(means, covars, viewmat):
        out, cache = project_forward(means, None, None, viewmat, K, W, H, covars=covars)
        return {"means2d": out.means2d, "conics": out.conics, "depths": out.depths}, cache

    # covars as a free 3x3 input: every entry, so the full (non-symmetric) gradient
    assert_gradcheck(forward, project_backward, dict(means=means, covars=covars,
                                                     viewmat=VIEW.copy()), rng=rng)
    # Chaining dcovars through covariance_backward gives the fused dquats, dscales.
    cot = ProjectedCotangents(rng.standard_normal((5, 2)), rng.standard_normal((5, 3)),
                              rng.standard_normal(5))
    _, c1 = project_forward(means, None, None, VIEW, K, W, H, covars=covars)
    g1 = project_backward(cot, c1)
    assert g1.dquats is None and g1.dscales is None
    chained = covariance_backward(g1.dcovars, cov_cache)
    _, c2 = project_forward(means, quats, scales, VIEW, K, W, H)
    g2 = project_backward(cot, c2)
    np.testing.assert_allclose(g2.dquats, chained.dquats, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g2.dscales, chained.dscales, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g2.dmeans, g1.dmeans, rtol=1e-12, atol=1e-12)


def _clamped_scene(rng):
    """Camera-space positions beyond the clamp on all four sides, boxes still on the image."""
    lxn, lxp, lyn, lyp = clamp_limits(K, W, H)
    z = np.array([3.0, 3.5, 4.0, 3.0])
    xz = np.array([lxp + 0.08, -lxn - 0.07, 0.1, -0.2])
    yz = np.array([0.05, -0.1, lyp + 0.06, -lyn - 0.06])
    cam = np.stack([xz * z, yz * z, z], -1)
    quats = rng.standard_normal((4, 4))
    scales = rng.uniform(0.4, 0.5, (4, 3))
    return camera_to_world(cam, VIEW), quats, scales


def test_gradcheck_with_the_clamp_active(rng):
    means, quats, scales = _clamped_scene(rng)
    out, cache = project_forward(means, quats, scales, VIEW, K, W, H)
    assert np.all(cache.valid)
    np.testing.assert_array_equal(cache.clamped_x, [True, True, False, False])
    np.testing.assert_array_equal(cache.clamped_y, [False, False, True, True])
    # Finite differences on every entry, through the clamped Jacobian.
    assert_gradcheck(projector(), project_backward,
                     dict(means=means, quats=quats, scales=scales, viewmat=VIEW.copy()), rng=rng)


def test_clamped_jacobian_derivatives():
    # Camera frame = world frame. Clamped: J_02 = -fx L / z does not move with x,
    # and dJ_02/dz = fx L / z^2. The wrong variants: forgetting the clamp in the
    # backward (2 fx x / z^3), or treating tx as a constant (2 fx tx / z^3).
    Kc = pinhole(f=50.0, cx=30.0)
    _, lxp, _, _ = clamp_limits(Kc, 64, 48)
    x, z, h = (lxp + 0.1) * 3.0, 3.0, 1e-6

    def J02(x, z):
        _, c = project_forward(np.array([[x, 0.0, z]]), np.array([[1.0, 0, 0, 0]]),
                               np.full((1, 3), 0.5), np.eye(4), Kc, 64, 48)
        assert c.valid[0] and c.clamped_x[0]
        return c.J[0, 0, 2]

    np.testing.assert_allclose(J02(x, z), -50.0 * lxp / z, rtol=1e-14)
    assert (J02(x + h, z) - J02(x - h, z)) == 0.0
    dz = (J02(x, z + h) - J02(x, z - h)) / (2 * h)
    np.testing.assert_allclose(dz, 50.0 * lxp / z**2, rtol=1e-7)
    assert not np.isclose(dz, 2 * 50.0 * x / z**3, rtol=1e-2)
    assert not np.isclose(dz, 2 * 50.0 * lxp * z / z**3, rtol=1e-2)


def test_cotangent_containers_agree(rng):
    means, quats, scales = random_scene(rng, 4)
    _, cache = project_forward(means, quats, scales, VIEW, K, W, H)
    dm, dc, dd = rng.standard_normal((4, 2)), rng.standard_normal((4, 3)), rng.standard_normal(4)
    a = project_backward(ProjectedCotangents(dm, dc, dd), cache)
    b = project_backward(ProjectedGaussians(dm, dc, dd, np.zeros((4, 2)), np.ones(4)), cache)
    c = project_backward({"dmeans2d": dm, "dconics": dc, "ddepths": dd}, cache)
    for g in (b, c):
        for f in ("dmeans", "dquats", "dscales", "dviewmat"):
            np.testing.assert_array_equal(getattr(a, f), getattr(g, f))
    np.testing.assert_array_equal(a.dviewmat[3], 0.0)
    # only ddepths: d depth / d mean = the third row of the view rotation
    g = project_backward(ProjectedCotangents(ddepths=np.ones(4)), cache)
    np.testing.assert_allclose(g.dmeans, np.tile(VIEW[2, :3], (4, 1)), atol=1e-14)


# --------------------------------------------------------------------------- #
# culling: no NaN, zero outputs and zero gradients
# --------------------------------------------------------------------------- #

def test_culled_gaussians_give_zeros_and_no_nan(rng):
    means, quats, scales = random_scene(rng, 8)
    Wv, tv = VIEW[:3, :3], VIEW[:3, 3]
    cam = means @ Wv.T + tv
    cam[0] = [0.3, 0.1, -2.0]        # behind the camera
    cam[1] = [0.0, 0.0, 0.0]         # exactly at the camera centre
    cam[2] = [0.0, 0.0, 0.005]       # in front of the near plane (0.01)
    cam[3] = [0.0, 0.0, 2e10]        # beyond the far plane
    cam[4] = [80.0, 0.0, 2.0]        # far off the image to the right
    cam[5] = [0.0, -60.0, 3.0]       # far above the image
    means = camera_to_world(cam, VIEW)
    quats[0] = 0.0                   # zero quaternion on top
    reference, _ = project_forward(means[6:], quats[6:], scales[6:], VIEW, K, W, H)
    for aa in (False, True):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            out, cache = project_forward(means, quats, scales, VIEW, K, W, H, antialiased=aa)
            g = project_backward(ProjectedCotangents(*(rng.standard_normal(a.shape) for a in
                                                       (out.means2d, out.conics, out.depths,
                                                        out.compensation))), cache)
        for arr in (*out, *g):
            assert np.all(np.isfinite(arr))
        np.testing.assert_array_equal(out.radii[:6], 0)
        assert np.all(out.radii[6:] > 0)
        for arr in (out.means2d, out.conics, out.depths, g.dmeans, g.dquats, g.dscales):
            np.testing.assert_array_equal(arr[:6], 0.0)
        # the kept Gaussians do not notice the culled ones
        np.testing.assert_allclose(out.means2d[6:], reference.means2d, atol=1e-13)
        np.testing.assert_allclose(out.conics[6:], reference.conics, atol=1e-13)
    assert out.compensation[0] == 0.0


def test_near_and_far_planes_are_inclusive():
    # gsplat's CUDA kernel culls z < near and z > far; z == near is kept.
    ones = np.array([[1.0, 0, 0, 0]])
    s = np.full((1, 3), 1e-3)
    kept, _ = project_forward(np.array([[0.0, 0.0, 0.5]]), ones, s, np.eye(4), pinhole(), 64, 48,
                              near=0.5)
    cut, _ = project_forward(np.array([[0.0, 0.0, 0.5]]), ones, s, np.eye(4), pinhole(), 64, 48,
                             near=0.5 + 1e-9)
    far, _ = project_forward(np.array([[0.0, 0.0, 9.0]]), ones, s, np.eye(4), pinhole(), 64, 48,
                             far=8.0)
    assert np.all(kept.radii > 0) and np.all(cut.radii == 0) and np.all(far.radii == 0)


def test_off_image_cut_uses_the_ceiled_box():
    # An isotropic Gaussian sweeping out of the image on the left (camera frame,
    # y = 0, z = 2): kept iff u + r_x > 0 with r_x = ceil(3.33 sqrt(Sigma'_00)) and,
    # by hand, Sigma'_00 = s^2 (f/z)^2 (1 + (tx/z)^2) + 0.3 (tx clamped).
    f, s, z = 50.0, 0.05, 2.0
    Kc = pinhole(f)
    lxn, _, _, _ = clamp_limits(Kc, 64, 48)
    xs = np.linspace(-2.0, -0.8, 241)
    n = len(xs)
    means = np.stack([xs, np.zeros(n), np.full(n, z)], -1)
    out, _ = project_forward(means, np.tile([1.0, 0, 0, 0], (n, 1)), np.full((n, 3), s),
                             np.eye(4), Kc, 64, 48)
    u = f * xs / z + Kc[0, 2]
    txz = np.maximum(xs / z, -lxn)
    rx = np.ceil(3.33 * np.sqrt(s**2 * (f / z) ** 2 * (1 + txz**2) + 0.3))
    kept = out.radii[:, 0] > 0
    assert kept.any() and (~kept).any() and (xs / z < -lxn).any()
    np.testing.assert_array_equal(kept, u + rx > 0)
    np.testing.assert_array_equal(out.radii[kept, 0], rx[kept])


def test_det_nonpositive_is_culled():
    # A non-PSD covariance given directly, without the low-pass: det Sigma' < 0.
    covars = np.diag([1.0, -1.0, 1.0])[None]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out, cache = project_forward(np.array([[0.0, 0.0, 3.0]]), None, None, np.eye(4),
                                     pinhole(), 64, 48, eps2d=0.0, covars=covars)
        g = project_backward(ProjectedCotangents(np.ones((1, 2)), np.ones((1, 3)), np.ones(1)),
                             cache)
    np.testing.assert_array_equal(out.radii, 0)
    np.testing.assert_array_equal(g.dcovars, 0.0)
    np.testing.assert_array_equal(g.dmeans, 0.0)


# --------------------------------------------------------------------------- #
# bad input
# --------------------------------------------------------------------------- #

def test_bad_inputs_are_named(rng):
    means, quats, scales = random_scene(rng, 3)
    with pytest.raises(ValueError, match="scales: axis 0"):
        project_forward(means, quats, scales[:2], VIEW, K, W, H)
    bad = means.copy()
    bad[2, 1] = np.inf
    with pytest.raises(ValueError, match=r"means: non-finite value inf at index \(2, 1\)"):
        project_forward(bad, quats, scales, VIEW, K, W, H)
    with pytest.raises(ValueError, match="viewmat: expected 2 dims"):
        project_forward(means, quats, scales, VIEW[None], K, W, H)
    with pytest.raises(ValueError, match="width: expected a positive int"):
        project_forward(means, quats, scales, VIEW, K, 64.0, H)
    with pytest.raises(ValueError, match="near: expected a finite value > 0"):
        project_forward(means, quats, scales, VIEW, K, W, H, near=0.0)
    with pytest.raises(ValueError, match="far: expected far > near"):
        project_forward(means, quats, scales, VIEW, K, W, H, near=1.0, far=0.5)
    with pytest.raises(ValueError, match="K: focal lengths must be positive"):
        project_forward(means, quats, scales, VIEW, -K, W, H)
    with pytest.raises(ValueError, match="pass quats and scales, or covars"):
        project_forward(means, None, None, VIEW, K, W, H)
    _, cache = project_forward(means, quats, scales, VIEW, K, W, H)
    with pytest.raises(ValueError, match="dmeans2d: axis 0"):
        project_backward(ProjectedCotangents(dmeans2d=np.zeros((2, 2))), cache)
