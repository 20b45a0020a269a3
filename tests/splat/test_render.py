"""render(): projection + tiles + compositing over a camera rig, and its backward.

The whole-chain gradchecks use scenes that keep a margin from every
discontinuity of the chain: those of the compositor (alpha clamp, 1/255 skip,
early stop, tile cut, depth order; see ``_composite_scenes.margins``) and those
of the projection (the radius ceil, the off-image cut, the Jacobian clamp).
"""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))  # for `import _composite_scenes`
from _composite_scenes import margins  # noqa: E402
from rwref.bench.splat import ring_rig  # noqa: E402
from rwref.nn.gradcheck import assert_gradcheck  # noqa: E402
from rwref.splat.projection import RADIUS_SIGMAS, clamp_limits, project_forward  # noqa: E402
from rwref.splat.render import RenderOutputs, render, render_backward  # noqa: E402

WRT = ["means", "quats", "scales", "opacities", "colors"]
BACKENDS = ["numpy", "numba"]


def chain_margins(g, viewmats, Ks, width, height, background):
    """The smallest margin of any camera from any discontinuity of the chain."""
    worst = dict(composite=np.inf, ceil=np.inf, edge=np.inf, clamp=np.inf, visible=0)
    for v in range(viewmats.shape[0]):
        p, cache = project_forward(g["means"], g["quats"], g["scales"], viewmats[v], Ks[v],
                                   width, height)
        live = p.radii[:, 0] > 0
        worst["visible"] += int(live.sum())
        opac = g["opacities"] if g["opacities"].ndim == 1 else g["opacities"][v]
        colors = g["colors"] if g["colors"].ndim == 2 else g["colors"][v]
        mg = margins(dict(means2d=p.means2d, conics=p.conics, opacities=opac, colors=colors,
                          depths=p.depths, radii=p.radii, width=width, height=height,
                          background=background))
        worst["composite"] = min(worst["composite"], mg["skip"], mg["stop"], mg["clamp"],
                                 mg["depth"], mg["tile"] / 10)
        a, b, c = (p.conics[live, k] for k in range(3))
        det = a * c - b * b
        ext = RADIUS_SIGMAS * np.sqrt(np.stack([c / det, a / det], 1))   # before the ceil
        if ext.size:
            worst["ceil"] = min(worst["ceil"], float(np.abs(ext - np.round(ext)).min()))
            u, w = p.means2d[live], p.radii[live]
            edges = np.abs(np.concatenate([u[:, 0] + w[:, 0], u[:, 0] - w[:, 0] - width,
                                           u[:, 1] + w[:, 1], u[:, 1] - w[:, 1] - height]))
            worst["edge"] = min(worst["edge"], float(edges.min()))
            lim = clamp_limits(Ks[v], width, height)
            xz = cache.means_cam[live, 0] / cache.means_cam[live, 2]
            yz = cache.means_cam[live, 1] / cache.means_cam[live, 2]
            worst["clamp"] = min(worst["clamp"], float(np.min(np.abs(np.concatenate(
                [xz + lim[0], xz - lim[1], yz + lim[2], yz - lim[3]])))))
    return worst


def gaussians_in_front(rng, n, per_camera=0, channels=3):
    """n Gaussians 3-6 m ahead of the ego (x forward), for a rig looking along +x."""
    x = rng.uniform(3.0, 6.0, n)
    means = np.stack([x, rng.uniform(-0.5, 0.5, n) * x, 1.5 + rng.uniform(-0.4, 0.4, n) * x], 1)
    opac_shape = (per_camera, n) if per_camera else (n,)
    col_shape = (per_camera, n, channels) if per_camera else (n, channels)
    return dict(means=means, quats=rng.standard_normal((n, 4)),
                scales=rng.uniform(0.15, 0.5, (n, 3)), opacities=rng.uniform(0.3, 0.9, opac_shape),
                colors=rng.uniform(-1, 1, col_shape))


def safe_chain_scene(seed, n=8, per_camera=False, width=20, height=18):
    viewmats, Ks = ring_rig(width, height, yaws_deg=(0.0, 12.0), fx_frac=1.0)
    background = np.array([0.2, 0.4, 0.6])
    rng = np.random.default_rng(seed)
    for _ in range(300):
        g = gaussians_in_front(rng, n, per_camera=2 if per_camera else 0)
        mg = chain_margins(g, viewmats, Ks, width, height, background)
        if (mg["composite"] >= 1e-3 and mg["ceil"] >= 5e-3 and mg["edge"] >= 1e-2
                and mg["clamp"] >= 1e-3 and mg["visible"] >= 2 * n - 2):
            return dict(g, viewmats=viewmats, Ks=Ks, width=width, height=height,
                        background=background)
    raise RuntimeError("safe_chain_scene: no safe scene found")


def _gradcheck(scene, backend, cotangent=None):
    def forward(**kw):
        return render(**kw, backend=backend)

    def backward(dy, cache):
        return render_backward(dy.semantic, dy.depth, dy.alpha, cache)
    return assert_gradcheck(forward, backward, scene, wrt=WRT, rng=np.random.default_rng(1),
                            cotangent=cotangent)


@pytest.mark.parametrize("per_camera", [False, True], ids=["shared", "per_camera"])
def test_gradcheck_whole_chain_numpy(per_camera):
    _gradcheck(safe_chain_scene(0, per_camera=per_camera), "numpy")


@pytest.mark.slow   # pure-Python speed under NUMBA_DISABLE_JIT
@pytest.mark.parametrize("per_camera", [False, True], ids=["shared", "per_camera"])
def test_gradcheck_whole_chain_numba(per_camera):
    _gradcheck(safe_chain_scene(0, per_camera=per_camera), "numba")


def test_depth_channel_gradient_reaches_the_means():
    # Cotangent on the rendered depth only: Eq. 4's d_i is camera z, so dL/dmeans must
    # include the projection's ddepths path (a renderer that treats d_i as a constant fails).
    scene = safe_chain_scene(1)
    out, cache = render(**scene, backend="numpy")
    rng = np.random.default_rng(2)
    cot = RenderOutputs(np.zeros_like(out.semantic), rng.standard_normal(out.depth.shape),
                        np.zeros_like(out.alpha))
    _gradcheck(scene, "numpy", cotangent=cot)
    g = render_backward(*cot, cache)
    assert np.abs(g.dmeans).max() > 1e-3 and not g.dcolors.any()


def test_one_gaussian_on_the_front_camera_axis():
    W, H, o, z = 20, 18, 0.8, 5.0
    viewmats, Ks = ring_rig(W, H)                      # 6 cameras, fx = 11, cx = 10, cy = 9
    fx = Ks[0, 0, 0]
    # camera x = -y_ego, camera y = -(z_ego - 1.5): put the mean on pixel centre (10.5, 9.5)
    means = np.array([[z, -0.5 * z / fx, 1.5 - 0.5 * z / fx]])
    s, bg = np.array([1.0, -1.0, 0.5]), np.array([0.0, 0.0, 1.0])
    out, _ = render(means, np.array([[1.0, 0, 0, 0]]), np.full((1, 3), 0.02), np.array([o]),
                    s[None], viewmats, Ks, W, H, bg)
    assert out.alpha[0, 9, 10] == pytest.approx(o, abs=1e-12)
    assert out.depth[0, 9, 10] == pytest.approx(o * z, abs=1e-11)
    np.testing.assert_allclose(out.semantic[0, 9, 10], o * s + (1 - o) * bg, atol=1e-12)
    assert not out.alpha[1:].any() and not out.depth[1:].any()          # the others miss it
    np.testing.assert_array_equal(out.semantic[1:], np.broadcast_to(bg, out.semantic[1:].shape))


def test_per_camera_attributes_equal_shared_ones_when_equal():
    scene = safe_chain_scene(2)
    shared, cache_s = render(**scene)
    per = dict(scene, opacities=np.stack([scene["opacities"]] * 2),
               colors=np.stack([scene["colors"]] * 2))
    out, cache_p = render(**per)
    for a, b in zip(shared, out):
        np.testing.assert_array_equal(a, b)
    cot = [np.random.default_rng(3).standard_normal(x.shape) for x in shared]
    gs, gp = render_backward(*cot, cache_s), render_backward(*cot, cache_p)
    assert gp.dopacities.shape == (2, 8) and gp.dcolors.shape == (2, 8, 3)
    np.testing.assert_allclose(gp.dopacities.sum(0), gs.dopacities, atol=1e-12)
    np.testing.assert_allclose(gp.dcolors.sum(0), gs.dcolors, atol=1e-12)
    np.testing.assert_allclose(gp.dmeans, gs.dmeans, atol=1e-12)


def test_backends_agree_on_a_six_camera_rig():
    rng = np.random.default_rng(4)
    n = 300
    ang = rng.uniform(0, 2 * np.pi, n)
    dist = rng.uniform(2.0, 12.0, n)
    means = np.stack([dist * np.cos(ang), dist * np.sin(ang), rng.uniform(-0.5, 3.0, n)], 1)
    g = (means, rng.standard_normal((n, 4)), rng.uniform(0.05, 0.6, (n, 3)),
         rng.uniform(0.05, 0.95, (6, n)), rng.uniform(0, 1, (n, 5)))
    viewmats, Ks = ring_rig(48, 32)
    bg = np.linspace(0, 1, 5)
    outs, grads = [], []
    for backend in BACKENDS:
        out, cache = render(*g, viewmats, Ks, 48, 32, bg, backend=backend)
        cot = [np.random.default_rng(5).standard_normal(x.shape) for x in out]
        outs.append(out)
        grads.append(render_backward(*cot, cache))
    for a, b in zip(outs[0], outs[1]):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    for a, b in zip(grads[0], grads[1]):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * max(1.0, np.abs(a).max()))
    assert (outs[0].alpha.reshape(6, -1).max(1) > 0.5).all()   # every camera sees something


def test_float32_in_float32_out():
    scene = safe_chain_scene(3)
    f32 = {k: (v.astype(np.float32) if isinstance(v, np.ndarray) and k in WRT else v)
           for k, v in scene.items()}
    out, cache = render(**f32)
    assert all(x.dtype == np.float32 for x in out)
    g = render_backward(*[np.ones_like(x) for x in out], cache)
    assert all(x.dtype == np.float32 for x in g)
    ref, _ = render(**scene)
    np.testing.assert_allclose(out.semantic, ref.semantic, atol=1e-4)


@pytest.mark.parametrize("backend", BACKENDS)
def test_empty_scene_renders_the_background_with_zero_grads(backend):
    viewmats, Ks = ring_rig(20, 18)
    bg = np.array([0.0, 1.0])
    out, cache = render(np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 3)), np.zeros(0),
                        np.zeros((0, 2)), viewmats, Ks, 20, 18, bg, backend=backend)
    np.testing.assert_array_equal(out.semantic, np.broadcast_to(bg, (6, 18, 20, 2)))
    assert not out.depth.any() and not out.alpha.any()
    g = render_backward(*[np.ones_like(x) for x in out], cache)
    assert [x.shape for x in g] == [(0, 3), (0, 4), (0, 3), (0,), (0, 2)]


def test_bad_input_is_named():
    scene = safe_chain_scene(0)
    cases = [
        (dict(means=np.full((8, 3), np.nan)), ValueError, "means"),
        (dict(opacities=np.full((3, 8), 0.5)), ValueError, "opacities"),
        (dict(opacities=np.full(8, 1.5)), ValueError, "opacities"),
        (dict(colors=np.zeros((8,))), ValueError, "colors"),
        (dict(viewmats=np.zeros((2, 3, 4))), ValueError, "viewmats"),
        (dict(Ks=np.zeros((3, 3, 3))), ValueError, "Ks"),
        (dict(background=np.zeros(2)), ValueError, "background"),
        (dict(backend="cuda"), ValueError, "backend"),
    ]
    for change, err, match in cases:
        with pytest.raises(err, match=match):
            render(**dict(scene, **change))
    # render checks the scene's values once, up front, and not each camera's rows again:
    # a bad value in any row, or in any camera's attributes, is still named.
    V = scene["viewmats"].shape[0]
    for name, shape, at in (("quats", None, (5, 2)), ("scales", None, (7, 0)),
                            ("colors", None, (3, 1)),
                            ("colors", (V,) + scene["colors"].shape, (V - 1, 6, 0)),
                            ("opacities", (V,) + scene["opacities"].shape, (V - 1, 4))):
        bad = np.array(np.broadcast_to(scene[name], shape or scene[name].shape))
        bad[at] = np.nan
        where = r"\(" + ", ".join(str(i) for i in at) + r"\)"
        with pytest.raises(ValueError, match=name + ": non-finite value nan at index " + where):
            render(**dict(scene, **{name: bad}))
    out, cache = render(**scene)
    with pytest.raises(ValueError, match="dsemantic"):
        render_backward(out.semantic[:1], out.depth, out.alpha, cache)
    bad = out.semantic.copy()
    bad[1, 2, 3, 1] = np.inf                        # the last camera's: checked up front
    with pytest.raises(ValueError, match=r"dsemantic: non-finite value inf at index \(1, 2, 3"):
        render_backward(bad, out.depth, out.alpha, cache)
    bad_depth = out.depth.copy()
    bad_depth[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="ddepth: non-finite"):
        render_backward(out.semantic, bad_depth, out.alpha, cache)


def test_camera_candidates_keep_every_gaussian_the_projection_keeps():
    # Gaussians all around a 6-camera rig, big and small, near and far, many just off-image.
    rng = np.random.default_rng(6)
    n = 4000
    ang = rng.uniform(0, 2 * np.pi, n)
    dist = np.exp(rng.uniform(np.log(0.05), np.log(60.0), n))
    means = np.stack([dist * np.cos(ang), dist * np.sin(ang), rng.uniform(-3, 6, n)], 1)
    quats = rng.standard_normal((n, 4))
    scales = np.exp(rng.uniform(np.log(0.01), np.log(3.0), (n, 3)))
    viewmats, Ks = ring_rig(64, 36)
    from rwref.splat.projection import camera_candidates
    total_kept = 0
    for v in range(6):
        p, _ = project_forward(means, quats, scales, viewmats[v], Ks[v], 64, 36)
        visible = np.flatnonzero(p.radii[:, 0] > 0)
        kept = camera_candidates(means, scales, viewmats[v], Ks[v], 64, 36, 0.01, 1e10)
        assert np.isin(visible, kept).all()
        total_kept += kept.size
    assert total_kept < 3 * n      # and it does prune (each camera sees a sixth or so)


def test_render_equals_the_unpruned_pipeline():
    from rwref.splat import composite
    rng = np.random.default_rng(7)
    n = 400
    ang = rng.uniform(0, 2 * np.pi, n)
    dist = rng.uniform(0.5, 15.0, n)
    means = np.stack([dist * np.cos(ang), dist * np.sin(ang), rng.uniform(-1, 4, n)], 1)
    g = (means, rng.standard_normal((n, 4)), rng.uniform(0.05, 1.0, (n, 3)),
         rng.uniform(0.1, 0.9, n), rng.uniform(0, 1, (n, 4)))
    viewmats, Ks = ring_rig(40, 24)
    bg = np.array([0.1, 0.2, 0.3, 0.4])
    out, _ = render(*g, viewmats, Ks, 40, 24, bg, backend="numpy")
    for v in range(6):
        p, _ = project_forward(g[0], g[1], g[2], viewmats[v], Ks[v], 40, 24)
        ref, _ = composite.composite_forward(p.means2d, p.conics, g[3], g[4], p.depths,
                                             p.radii, 40, 24, bg)
        np.testing.assert_allclose(out.semantic[v], ref.image, rtol=0, atol=1e-12)
        np.testing.assert_allclose(out.depth[v], ref.depth, rtol=0, atol=1e-11)
