"""The Numba EWA projection (projection_numba) against its NumPy twin (projection.py)."""

import os
import sys

import numpy as np
import pytest

from rwref.nn.gradcheck import assert_gradcheck
from rwref.reference.cases_splat_projection import (CAMERA_HEIGHT, CAMERA_K, CAMERA_VIEWMAT,
                                                    CAMERA_WIDTH, camera_to_world, random_scene)
from rwref.splat.fast import projection_numba
from rwref.splat.fast.projection_numba import (ProjectionNumbaCache, project_backward_numba,
                                               project_forward_numba)
from rwref.splat.projection import (ProjectedCotangents, ProjectedGaussians, ProjectionCache,
                                    clamp_limits, project_backward, project_forward)

sys.path.insert(0, os.path.dirname(os.path.dirname(__file__)))  # tests/splat: test_projection
from test_projection import assert_margins  # noqa: E402
from test_projection import projector as reference_projector  # noqa: E402

K, W, H, VIEW = CAMERA_K, CAMERA_WIDTH, CAMERA_HEIGHT, CAMERA_VIEWMAT
FAR = 9.0            # the mixed scene puts some Gaussians beyond it
# (rtol, atol as a fraction of the array's largest entry). float32: the reference computes
# Sigma (and, with a float32 viewmat, the camera frame and Sigma_c) in float32, the twin in
# float64, so they differ by the reference's own rounding, amplified where terms cancel
# (thin Gaussians: det C in the compensation, dscales, dcovars). Over 30 seeds of
# mixed_scene the worst entry needed atol = 4e-5 x max; 1e-4 leaves a margin.
TOL = {np.float64: (1e-10, 1e-10), np.float32: (1e-5, 1e-4)}
# name -> (dtype of means, quats, scales; dtype of viewmat)
DTYPES = {"float64": (np.float64, np.float64), "float32": (np.float32, np.float64),
          "float32_viewmat32": (np.float32, np.float32)}


def mixed_scene(rng, n=400):
    """Every case of the contract, in camera space, then moved into the world: ordinary
    Gaussians; behind the camera, inside the near plane, beyond FAR; far off the image;
    beyond the clamp on all four sides with boxes still on the image; zero and unnormalised
    quaternions; strongly anisotropic scales."""
    lxn, lxp, lyn, lyp = clamp_limits(K, W, H)
    z = rng.uniform(0.5, 8.5, n)
    xz = rng.uniform(-0.9 * lxn, 0.9 * lxp, n)
    yz = rng.uniform(-0.9 * lyn, 0.9 * lyp, n)
    k = n // 16
    z[:k] = rng.uniform(-3.0, 0.0, k)                        # behind the camera
    z[k:2 * k] = rng.uniform(0.0, 0.009, k)                  # in front of the near plane
    z[2 * k:3 * k] = rng.uniform(FAR + 0.1, 20.0, k)          # beyond the far plane
    xz[3 * k:4 * k] = rng.choice([-1, 1], k) * rng.uniform(4.0, 9.0, k)   # off the image
    z[4 * k:8 * k] = rng.uniform(1.0, 2.5, 4 * k)            # clamped, big enough to be seen
    xz[4 * k:5 * k] = lxp + rng.uniform(0.02, 0.3, k)
    xz[5 * k:6 * k] = -lxn - rng.uniform(0.02, 0.3, k)
    yz[6 * k:7 * k] = lyp + rng.uniform(0.02, 0.3, k)
    yz[7 * k:8 * k] = -lyn - rng.uniform(0.02, 0.3, k)
    cam = np.stack([xz * z, yz * z, z], -1)
    quats = rng.standard_normal((n, 4)) * rng.uniform(0.3, 3.0, (n, 1))   # not unit norm
    quats[8 * k:8 * k + 3] = 0.0                              # R = I
    scales = np.exp(rng.uniform(np.log(0.01), np.log(0.8), (n, 3)))     # anisotropic
    scales[4 * k:8 * k] = rng.uniform(0.4, 0.8, (4 * k, 3))
    return camera_to_world(cam, VIEW), quats, scales


def _cast(dtypes, means, quats, scales):
    gdt, vdt = DTYPES[dtypes]
    return means.astype(gdt), quats.astype(gdt), scales.astype(gdt), VIEW.astype(vdt)


def _assert_close(name, got, ref, dtype):
    rtol, atol_frac = TOL[dtype]
    assert got.dtype == ref.dtype, f"{name}: dtype {got.dtype}, reference {ref.dtype}"
    assert got.shape == ref.shape, name
    atol = atol_frac * max(1.0, float(np.abs(ref).max(initial=0.0)))
    np.testing.assert_allclose(got, ref, rtol=rtol, atol=atol, err_msg=name)


def _both(means, quats, scales, viewmat, antialiased=False, cot=None, rng=None, **kw):
    """Forward and backward of both twins: (ref out, got out, ref grads, got grads)."""
    ref, rc = project_forward(means, quats, scales, viewmat, K, W, H, antialiased=antialiased,
                              **kw)
    got, gc = project_forward_numba(means, quats, scales, viewmat, K, W, H,
                                    antialiased=antialiased, **kw)
    if cot is None:
        cot = ProjectedCotangents(*(rng.standard_normal(a.shape) for a in
                                    (ref.means2d, ref.conics, ref.depths, ref.compensation)))
    return ref, got, project_backward(cot, rc), project_backward_numba(cot, gc), rc


def _assert_parity(ref, got, gref, ggot, dtype):
    np.testing.assert_array_equal(got.radii, ref.radii)          # the same Gaussians kept
    assert got.radii.dtype == np.int32
    for name in ("means2d", "conics", "depths", "compensation"):
        _assert_close(name, getattr(got, name), getattr(ref, name), dtype)
    for name in ("dmeans", "dquats", "dscales", "dviewmat", "dcovars"):
        _assert_close(name, getattr(ggot, name), getattr(gref, name), dtype)


# --------------------------------------------------------------------------- #
# parity with the NumPy twin
# --------------------------------------------------------------------------- #

@pytest.mark.parametrize("antialiased", [False, True], ids=["plain", "antialiased"])
@pytest.mark.parametrize("dtypes", list(DTYPES))
@pytest.mark.parametrize("seed", [0, 1])
def test_mixed_scene_matches_the_reference(seed, dtypes, antialiased):
    rng = np.random.default_rng(seed)
    means, quats, scales, view = _cast(dtypes, *mixed_scene(rng))
    ref, got, gref, ggot, rc = _both(means, quats, scales, view, antialiased, rng=rng, far=FAR)
    # the scene has every case: kept, culled by depth and off the image, clamped 4 ways
    cam = rc.means_cam
    lxn, lxp, lyn, lyp = clamp_limits(K, W, H)
    xz, yz = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
    v = rc.valid
    assert (cam[:, 2] < 0).any() and (cam[:, 2] > FAR).any() and (~v).sum() > 50
    assert ((cam[:, 2] > 0.01) & (cam[:, 2] < FAR) & ~v).sum() >= 10   # off the image
    for side in (xz > lxp, xz < -lxn, yz > lyp, yz < -lyn):
        assert (v & side).sum() >= 5
    assert v[(np.abs(quats) == 0).all(1)].any() and v.sum() > 200
    _assert_parity(ref, got, gref, ggot, DTYPES[dtypes][0])
    if dtypes != "float64":
        # The float32 gap is the reference's rounding: on the float64 copy of the same
        # inputs the reference agrees with the twin at float64 tolerances (up to the final
        # rounding of the outputs the twin returns in float32, like the reference).
        up = [a.astype(np.float64) for a in (means, quats, scales, view)]
        cot = ProjectedCotangents(*(np.random.default_rng(seed + 7).standard_normal(a.shape)
                                    for a in (ref.means2d, ref.conics, ref.depths, ref.depths)))
        ref64, rc64 = project_forward(*up, K, W, H, antialiased=antialiased, far=FAR)
        g64 = project_backward(cot, rc64)
        _, gc = project_forward_numba(means, quats, scales, view, K, W, H,
                                      antialiased=antialiased, far=FAR)
        g = project_backward_numba(cot, gc)
        np.testing.assert_array_equal(got.radii, ref64.radii)
        for a, b in zip((*got[:3], got[4], *g), (*ref64[:3], ref64[4], *g64)):
            tol = 1e-10 if a.dtype == np.float64 else 1e-7
            np.testing.assert_allclose(a, b, rtol=tol, atol=tol * np.abs(b).max(initial=0.0))


@pytest.mark.parametrize("antialiased", [False, True], ids=["plain", "antialiased"])
def test_partial_cotangents_and_containers(rng, antialiased):
    means, quats, scales = mixed_scene(rng, 64)
    dm = rng.standard_normal((64, 2))
    for cot in (ProjectedCotangents(ddepths=rng.standard_normal(64)),       # the rest None
                {"dmeans2d": dm, "dconics": rng.standard_normal((64, 3))},
                ProjectedGaussians(dm, rng.standard_normal((64, 3)), rng.standard_normal(64),
                                   np.zeros((64, 2), np.int32), rng.standard_normal(64)),
                ProjectedCotangents(dcompensation=rng.standard_normal(64))):
        ref, got, gref, ggot, _ = _both(means, quats, scales, VIEW, antialiased, cot=cot)
        _assert_parity(ref, got, gref, ggot, np.float64)


def test_exact_boundaries_take_the_reference_branch(rng):
    # Camera = world, fx = fy = 64, z = 1, so x/z, y/z and u = 64 x + 32 are exact: x/z
    # lands exactly on the clamp limits (unclamped branch) and u + r_x, v + r_y exactly on
    # 0 for many of the swept positions (off the image: u + r_x <= 0 is culled).
    Kc = np.array([[64.0, 0.0, 32.0], [0.0, 64.0, 24.0], [0.0, 0.0, 1.0]])
    lxn, lxp, lyn, lyp = clamp_limits(Kc, 64, 48)
    sweep = np.arange(-1.0, -0.3, 1 / 64)                   # u, v from -32 to +12.8 px
    cam = np.concatenate([
        np.stack([[-lxn, lxp, 0.0, 0.1], [0.0, 0.1, -lyn, lyp], np.ones(4)], 1),
        np.stack([sweep, np.zeros_like(sweep), np.ones_like(sweep)], 1),
        np.stack([np.zeros_like(sweep), sweep * 0.75, np.ones_like(sweep)], 1)])
    n = cam.shape[0]
    quats, scales = np.tile([1.0, 0, 0, 0], (n, 1)), np.full((n, 3), 0.05)
    cot = ProjectedCotangents(*(rng.standard_normal(s) for s in ((n, 2), (n, 3), n, n)))
    ref, rc = project_forward(cam, quats, scales, np.eye(4), Kc, 64, 48)
    x = cam[:, 0]                    # R = I: Sigma'_00 = s^2 64^2 (1 + x^2) + 0.3 at z = 1
    rx = np.ceil(3.33 * np.sqrt(0.05 ** 2 * 64 ** 2 * (1 + x * x) + 0.3))
    assert ((64 * x + 32 + rx == 0) & (cam[:, 1] == 0)).any()       # exactly on the cut
    assert not rc.clamped_x[:2].any() and not rc.clamped_y[2:4].any()
    got, gc = project_forward_numba(cam, quats, scales, np.eye(4), Kc, 64, 48)
    _assert_parity(ref, got, project_backward(cot, rc), project_backward_numba(cot, gc),
                   np.float64)


def test_zero_and_tiny_quaternions(rng):
    # |q| = 0 (R = I, dq = 0), below the 1e-12 floor (q^ = q / 1e-12, dq = dq^ / 1e-12),
    # exactly on it, above it.
    quats = rng.standard_normal((5, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    quats *= np.array([0.0, 3e-13, 1e-12, 1e-11, 1.0])[:, None]
    means, _, scales = random_scene(rng, 5)
    ref, got, gref, ggot, _ = _both(means, quats, scales, VIEW, rng=rng)
    assert ggot.dquats[0].tolist() == [0.0] * 4 and np.abs(ggot.dquats[1]).max() > 1e9
    _assert_parity(ref, got, gref, ggot, np.float64)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_empty(dtype):
    z = [np.zeros((0, d), dtype) for d in (3, 4, 3)]
    ref, got, gref, ggot, _ = _both(*z, VIEW, cot=ProjectedCotangents())
    _assert_parity(ref, got, gref, ggot, dtype)
    assert got.means2d.shape == (0, 2) and ggot.dcovars.shape == (0, 3, 3)
    np.testing.assert_array_equal(ggot.dviewmat, 0.0)


def test_parallel_and_serial_drivers_agree_bitwise(rng, monkeypatch):
    # Above PARALLEL_MIN_GAUSSIANS the prange driver runs; its chunks are fixed, so the
    # dviewmat partial sums (and everything else) do not depend on the thread count.
    n = projection_numba.PARALLEL_MIN_GAUSSIANS + 3 * projection_numba.CHUNK + 5
    means, quats, scales = mixed_scene(rng, n)
    cot = ProjectedCotangents(rng.standard_normal((n, 2)), rng.standard_normal((n, 3)),
                              rng.standard_normal(n), rng.standard_normal(n))
    runs = []
    for threshold in (0, 10 ** 9):                     # always parallel, never parallel
        monkeypatch.setattr(projection_numba, "PARALLEL_MIN_GAUSSIANS", threshold)
        out, cache = project_forward_numba(means, quats, scales, VIEW, K, W, H,
                                           antialiased=True)
        runs.append((out, project_backward_numba(cot, cache)))
    for a, b in zip((*runs[0][0], *runs[0][1]), (*runs[1][0], *runs[1][1])):
        np.testing.assert_array_equal(a, b)
    ref, _, gref, _, _ = _both(means, quats, scales, VIEW, True, cot=cot)
    _assert_parity(ref, runs[0][0], gref, runs[0][1], np.float64)


# --------------------------------------------------------------------------- #
# gradients (float64, finite differences on every entry)
# --------------------------------------------------------------------------- #

def projector(antialiased=False):
    return reference_projector(antialiased, project=project_forward_numba)


def clamped_scene(rng):
    """Beyond the clamp on all four sides, boxes on the image (as test_projection's)."""
    lxn, lxp, lyn, lyp = clamp_limits(K, W, H)
    z = np.array([3.0, 3.5, 4.0, 3.0])
    xz = np.array([lxp + 0.08, -lxn - 0.07, 0.1, -0.2])
    yz = np.array([0.05, -0.1, lyp + 0.06, -lyn - 0.06])
    means = camera_to_world(np.stack([xz * z, yz * z, z], -1), VIEW)
    return means, rng.standard_normal((4, 4)), rng.uniform(0.4, 0.5, (4, 3))


@pytest.mark.parametrize("case", ["random0", "random1", "antialiased", "clamped"])
def test_gradcheck(case):
    rng = np.random.default_rng(["random0", "random1", "antialiased", "clamped"].index(case))
    if case == "clamped":
        scene = clamped_scene(rng)
        _, cache = assert_margins(*scene, min_clamp_gap=0.01)
        assert cache.clamped_x[:2].all() and cache.clamped_y[2:].all()
    else:
        scale_range = (0.02, 0.2) if case == "antialiased" else (0.05, 0.4)
        scene = random_scene(rng, 6, scale_range=scale_range)
        assert_margins(*scene)
    means, quats, scales = scene
    assert_gradcheck(projector(antialiased=case == "antialiased"), project_backward_numba,
                     dict(means=means, quats=quats, scales=scales, viewmat=VIEW.copy()), rng=rng)


# --------------------------------------------------------------------------- #
# render() dispatch, bad input
# --------------------------------------------------------------------------- #

@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_render_backends_use_their_projection(dtype):
    from rwref.bench.splat import ring_rig
    from rwref.splat.render import render, render_backward
    rng = np.random.default_rng(8)
    n = 200
    ang, dist = rng.uniform(0, 2 * np.pi, n), rng.uniform(2.0, 10.0, n)
    means = np.stack([dist * np.cos(ang), dist * np.sin(ang), rng.uniform(-0.5, 3.0, n)], 1)
    g = [a.astype(dtype) for a in (means, rng.standard_normal((n, 4)),
                                   rng.uniform(0.05, 0.6, (n, 3)), rng.uniform(0.1, 0.9, n),
                                   rng.uniform(0, 1, (n, 3)))]
    viewmats, Ks = ring_rig(40, 24)
    results = {}
    for backend, cache_type in (("numpy", ProjectionCache), ("numba", ProjectionNumbaCache)):
        out, cache = render(*g, viewmats, Ks, 40, 24, np.zeros(3, dtype), backend=backend)
        assert all(isinstance(c, cache_type) for c in cache.projection)
        cot = [np.random.default_rng(9).standard_normal(x.shape).astype(dtype) for x in out]
        results[backend] = (*out, *render_backward(*cot, cache))
    for a, b in zip(results["numpy"], results["numba"]):
        tol = 1e-10 if dtype == np.float64 else 2e-4
        np.testing.assert_allclose(b, a, rtol=tol, atol=tol * max(1.0, np.abs(a).max()))


BAD = [
    (dict(scales="short"), "scales: axis 0"),
    (dict(means="nan"), r"means: non-finite value nan at index \(1, 2\)"),
    (dict(quats="inf"), r"quats: non-finite value inf"),
    (dict(viewmat=VIEW[None]), "viewmat: expected 2 dims"),
    (dict(K=-K), "K: focal lengths must be positive"),
    (dict(width=64.0), "width: expected a positive int"),
    (dict(height=0), "height: expected a positive int"),
    (dict(near=0.0), "near: expected a finite value > 0"),
    (dict(near=1.0, far=0.5), "far: expected far > near"),
    (dict(eps2d=np.nan), "eps2d: expected a finite value"),
]


@pytest.mark.parametrize("change, match", BAD, ids=[m.split(":")[0] + str(i)
                                                    for i, (_, m) in enumerate(BAD)])
def test_bad_input_gives_the_reference_message(rng, change, match):
    means, quats, scales = random_scene(rng, 3)
    args = dict(means=means, quats=quats, scales=scales, viewmat=VIEW, K=K, width=W, height=H)
    for key, val in change.items():
        if isinstance(val, str) and val == "short":
            val = args[key][:2]
        elif isinstance(val, str):                   # "nan" or "inf" at index (1, 2)
            val, bad = args[key].copy(), float(val)
            val[1, 2] = bad
        args[key] = val
    messages = []
    for fn in (project_forward, project_forward_numba):
        with pytest.raises(ValueError, match=match) as err:
            fn(**args)
        messages.append(str(err.value))
    assert messages[0] == messages[1]


def test_bad_cotangent_and_missing_quats(rng):
    means, quats, scales = random_scene(rng, 3)
    _, cache = project_forward_numba(means, quats, scales, VIEW, K, W, H)
    with pytest.raises(ValueError, match="dmeans2d: axis 0"):
        project_backward_numba(ProjectedCotangents(dmeans2d=np.zeros((2, 2))), cache)
    with pytest.raises(ValueError, match="no covars= path"):
        project_forward_numba(means, None, scales, VIEW, K, W, H)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_camera_candidates_twin_gives_the_same_indices(dtype):
    from rwref.bench.splat import ring_rig
    from rwref.splat.projection import camera_candidates
    rng = np.random.default_rng(6)       # the scene of test_render's candidates test
    n = 4000
    ang, dist = rng.uniform(0, 2 * np.pi, n), np.exp(rng.uniform(np.log(0.05), np.log(60.0), n))
    means = np.stack([dist * np.cos(ang), dist * np.sin(ang), rng.uniform(-3, 6, n)], 1)
    scales = np.exp(rng.uniform(np.log(0.01), np.log(3.0), (n, 3)))
    scales[::7] *= -1                    # only |scale| counts
    means, scales = means.astype(dtype), scales.astype(dtype)
    viewmats, Ks = ring_rig(64, 36)
    for v in range(6):
        ref = camera_candidates(means, scales, viewmats[v], Ks[v], 64, 36, 0.01, 30.0)
        got = projection_numba.camera_candidates_numba(means, scales, viewmats[v], Ks[v], 64,
                                                       36, 0.01, 30.0)
        assert 0 < ref.size < n
        np.testing.assert_array_equal(got, ref)
    assert projection_numba.camera_candidates_numba(means[:0], scales[:0], viewmats[0], Ks[0],
                                                    64, 36, 0.01, 30.0).size == 0
