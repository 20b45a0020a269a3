"""Reference cases "render_smoke" (Eq. 1-5 end to end) and "projection_antialiased" (Eq. 3).

``render_smoke``: :func:`rwref.splat.render.render` (backend "numpy", the readable
reference) of N = 8 Gaussians into V = 2 cameras of 24 x 20 px (W x H), C = 3 colour
channels, float64, and :func:`~rwref.splat.render.render_backward` to the 3D parameters.
Per camera v (Eq. 2-5):

    Sigma = R(q/|q|) diag(s)^2 R^T                     q = (w, x, y, z), s linear (no exp)
    t = W_v mu + t_v,  Sigma' = J W_v Sigma W_v^T J^T + 0.3 I     (EWA, gsplat's clamp of J)
    u = fx x/z + cx,  v = fy y/z + cy                  (no half-pixel shift here ...)
    x_p = (col + 0.5, row + 0.5)                       (... it is in the pixel centres)
    alpha_i = min(0.999, o_i exp(-1/2 d^T Sigma'^-1 d)),  d = x_p - (u, v)
    skip alpha_i < 1/255; stop *before* the Gaussian with T_i (1 - alpha_i) <= 1e-4
    S_p = sum_i c_i alpha_i T_i + T_final bg,  D_p = sum_i z_i alpha_i T_i,  A_p = 1 - T_final

Conventions that trip porters (and what the wrong choice gives):
  * quats are (w, x, y, z) and need not be unit (normalised inside); scipy's (x, y, z, w)
    order gives other rotations, so every conic and every quats gradient differs.
  * viewmats (V, 4, 4) are world -> camera, OpenCV axes (x right, y down, z forward);
    passing camera -> world, or OpenGL axes (y up, z backward), culls or mirrors them.
  * scales are the standard deviations themselves and opacities are used as they are (no
    exp / sigmoid activation as in 3DGS's parameterisation).
  * D is *not* divided by alpha (the background depth is 0): D / A differs wherever A < 1.
  * the background colour enters S with weight T_final (left out, S is too dark wherever
    T_final > 0, i.e. almost everywhere).
  * Gaussians are visited by camera z (the projection's depths), not by index or distance.
  * gradients of a Gaussian seen by both cameras are the sum of the two cameras'.
Scene: a stack of four wide, near-opaque Gaussians (0..3) on one ray of camera 0, so
pixels there stop early (in camera 1 the stack fans out); three ordinary ones (4..6); one
(7) beyond camera 1's right edge (culled there: rows 0 in camera 1, its gradients come
from camera 0 alone). Every Gaussian-pixel pair keeps a relative margin >= 1e-3 from the
skip (o G = 1/255) and the early stop (T (1 - alpha) = 1e-4); none is clamped (o G <=
0.999 (1 - 1e-3)); depths differ by >= 1e-3 relative; 3.33 sqrt(Sigma'_kk) is >= 1e-3 from
an integer (radii), and x/z, y/z are >= 1e-2 relative from gsplat's clamp limits, boxes
>= 0.05 px from the off-image cut. The case asserts all of it (:func:`pair_margins`,
:func:`projection_margins`).

Intermediates, per camera v in forward order: cam<v>.means2d (N, 2), .conics (N, 3)
[a, b, c] of [[a, b], [b, c]] = Sigma'^-1, .depths (N,) camera z, .radii (N, 2) (float64
of int32), .T_final (H, W); culled rows are 0.
Float32, measured by running the same ops on float32 casts of every input (the
compositor runs in float32; rwref's projection widens Sigma' and its inverse to float64).
Max relative error over the entries above 1 % of the largest of their kind / max
absolute error over the largest entry: outputs 7e-6 / 1.3e-6, intermediates 1.8e-6 /
8e-7, gradients 1.3e-5 / 3e-6. Tolerances (rtol, atol): output.* (2e-5, 1e-6),
intermediate.* (5e-6, 1e-6), grad.* (5e-5, 2e-5): every entry passes with >= 4x headroom
(max |err| / (atol + rtol |x|) <= 0.25); radii are exact.

``projection_antialiased``: the six Gaussians of the "projection" case (other draws:
four ordinary ones, one clamped in x, one behind the camera) through
:func:`~rwref.splat.projection.project_forward` with ``antialiased=True``: the extra
output compensation = sqrt(max(0, det(Sigma' - 0.3 I) / det(Sigma'))) (gsplat's
antialiased mode multiplies opacities by it; that product is not part of this case) and
its gradient with a cotangent on it. Keys as "projection" plus output.compensation and
cotangent.compensation. Pitfalls: eps2d left out of the ratio (compensation = 1 for
every Gaussian), sqrt(det Sigma' / det(Sigma' - 0.3 I)) inverted (> 1), gradients of
the compensation dropped (dmeans, dquats, dscales then differ wherever dcomp != 0).
Float32 measured (as above; rwref computes Sigma' onward and the whole backward in
float64 even for float32 inputs, so a float32 port rounds more than this): outputs 5e-7
/ 4e-7, intermediates 1.1e-5 / 4e-7, gradients 6e-6 / 2e-6; tolerances output.* (1e-5,
1e-6), intermediate.* (2e-5, 5e-6), grad.* (1e-5, 5e-6) (>= 10x headroom, for that
reason).
"""

from __future__ import annotations

import numpy as np

from ..splat.covariance import quat_to_rotmat_forward
from ..splat.projection import (RADIUS_SIGMAS, ProjectedCotangents, clamp_limits,
                                    project_backward, project_forward)
from ..splat.render import render, render_backward

from .cases_splat_projection import CAMERA_K, CAMERA_VIEWMAT, projection_scene
from .registry import case_arrays, register

__all__ = ["RENDER_WIDTH", "RENDER_HEIGHT", "RENDER_KS", "RENDER_VIEWMATS", "render_scene",
           "pair_margins", "projection_margins", "RERUN", "FORWARD"]

RENDER_WIDTH, RENDER_HEIGHT = 24, 20
ALPHA_MAX, ALPHA_MIN, T_MIN = 0.999, 1.0 / 255.0, 1e-4
MIN_MARGIN = 1e-3
# Two cameras with different intrinsics (so a swapped K shows up), 40 degrees apart.
RENDER_KS = np.array([[[22.0, 0.0, 12.4], [0.0, 21.0, 9.6], [0.0, 0.0, 1.0]],
                      [[20.0, 0.0, 11.7], [0.0, 23.0, 10.3], [0.0, 0.0, 1.0]]])


def _viewmat(q_wxyz, t) -> np.ndarray:
    R, _ = quat_to_rotmat_forward(np.asarray([q_wxyz], np.float64))
    vm = np.eye(4)
    vm[:3, :3], vm[:3, 3] = R[0], t
    return vm


_A = np.deg2rad(40.0)
RENDER_VIEWMATS = np.stack([_viewmat([0.98, 0.06, -0.1, 0.05], [0.2, -0.1, 4.0]),
                            _viewmat([np.cos(_A / 2), 0.03, np.sin(_A / 2), -0.04],
                                     [-0.3, 0.2, 4.5])])


def _cam_to_world(means_cam, v):
    return (means_cam - RENDER_VIEWMATS[v, :3, 3]) @ RENDER_VIEWMATS[v, :3, :3]


def _from_pixels(u, v, z, K):
    return np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)


def pair_margins(means2d, conics, opacities, depths, radii, width, height, pixels=None) -> dict:
    """Relative distances of every evaluated Gaussian-pixel pair from the thresholds.

    A brute force over all pixels (or the (y, x) index arrays ``pixels``), Gaussians in
    depth order, sharing no code with the compositor. A pair outside a Gaussian's box
    has o G < exp(-3.33^2 / 2) < 0.998 / 255, so it is skipped with or without tiles.
    Returns skip = min |o G 255 - 1|, clamp = min |o G / 0.999 - 1|, stop = min
    |T (1 - alpha) / 1e-4 - 1| over the pairs the rasteriser evaluates, depth = the smallest
    relative depth gap between two Gaussians added at one pixel, the counts of skipped /
    stopped / clamped pairs, and T_final of the pixels.
    """
    if pixels is None:
        pixels = np.nonzero(np.ones((height, width), bool))
    py, px = pixels[0] + 0.5, pixels[1] + 0.5
    T, done = np.ones(px.size), np.zeros(px.size, bool)
    last_depth = np.full(px.size, np.nan)             # depth of the pixel's last added one
    out = dict(skip=np.inf, clamp=np.inf, stop=np.inf, depth=np.inf, n_skipped=0,
               n_stopped=0, n_clamped=0)
    live = (radii[:, 0] > 0) & (radii[:, 1] > 0) & (opacities >= ALPHA_MIN)
    for g in sorted(np.flatnonzero(live), key=lambda i: (float(depths[i]), i)):
        a, b, c = conics[g]
        dx, dy = px - means2d[g, 0], py - means2d[g, 1]
        og = opacities[g] * np.exp(-(0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy))
        ev = ~done
        if not ev.any():
            break
        out["skip"] = min(out["skip"], float(np.abs(og[ev] / ALPHA_MIN - 1).min()))
        out["clamp"] = min(out["clamp"], float(np.abs(og[ev] / ALPHA_MAX - 1).min()))
        out["n_skipped"] += int((og[ev] < ALPHA_MIN).sum())
        out["n_clamped"] += int((og[ev] > ALPHA_MAX).sum())
        use = ev & (og >= ALPHA_MIN)
        nt = T * (1 - np.minimum(og, ALPHA_MAX))
        if use.any():
            out["stop"] = min(out["stop"], float(np.abs(nt[use] / T_MIN - 1).min()))
        stopped = use & (nt <= T_MIN)
        out["n_stopped"] += int(stopped.sum())
        done |= stopped
        added = use & ~stopped
        # two Gaussians that pass the alpha test at one pixel must not tie in depth (their
        # order would depend on rounding); consecutive ones suffice, the others lie between
        gap = (depths[g] - last_depth[use]) / depths[g]
        gap = gap[np.isfinite(gap)]
        if gap.size:
            out["depth"] = min(out["depth"], float(gap.min()))
        last_depth[added] = depths[g]
        T = np.where(added, nt, T)
    out["T_final"] = T
    return out


def projection_margins(means, quats, scales, viewmat, K, width, height) -> dict:
    """Distances of one camera's projection from its jumps and kinks (kept rows only).

    radius: min |3.33 sqrt(Sigma'_kk) - round(.)| (the ceil); clamp: min relative distance
    of x/z, y/z from gsplat's limits; cut: min px distance of u +- r_x, v +- r_y from the
    off-image cut (all rows); depth: min relative gap between kept depths.
    """
    proj, cache = project_forward(means, quats, scales, viewmat, K, width, height)
    keep = proj.radii[:, 0] > 0
    S = cache.covars2d_blur[keep]
    ext = RADIUS_SIGMAS * np.sqrt(np.stack([S[:, 0, 0], S[:, 1, 1]], 1))
    lxn, lxp, lyn, lyp = clamp_limits(K, width, height)
    xz = cache.means_cam[keep, 0] / cache.means_cam[keep, 2]
    yz = cache.means_cam[keep, 1] / cache.means_cam[keep, 2]
    clamp = min(np.abs(xz / lxp - 1).min(), np.abs(-xz / lxn - 1).min(),
                np.abs(yz / lyp - 1).min(), np.abs(-yz / lyn - 1).min())
    # the box before the off-image cut (the cache zeroes J on culled rows): J again
    x, y, z = cache.means_cam.T
    zs = np.where(z > 0, z, 1.0)
    u, v = K[0, 0] * x / zs + K[0, 2], K[1, 1] * y / zs + K[1, 2]
    J = np.zeros((z.size, 2, 3))
    J[:, 0, 0], J[:, 1, 1] = K[0, 0] / zs, K[1, 1] / zs
    J[:, 0, 2] = -K[0, 0] * np.clip(x / zs, -lxn, lxp) / zs
    J[:, 1, 2] = -K[1, 1] * np.clip(y / zs, -lyn, lyp) / zs
    blur = J @ cache.covars_cam @ np.swapaxes(J, 1, 2) + 0.3 * np.eye(2)
    r = np.ceil(RADIUS_SIGMAS * np.sqrt(np.stack([blur[:, 0, 0], blur[:, 1, 1]], 1)))
    front = z > 0
    cut = np.abs(np.concatenate([u + r[:, 0], u - r[:, 0] - width, v + r[:, 1],
                                 v - r[:, 1] - height])[np.tile(front, 4)]).min()
    d = np.sort(proj.depths[keep])
    return dict(radius=float(np.abs(ext - np.round(ext)).min()), clamp=float(clamp),
                cut=float(cut), depth=float((np.diff(d) / d[1:]).min()) if d.size > 1
                else np.inf, n_kept=int(keep.sum()))


def render_scene(rng: np.random.Generator, max_tries: int = 200) -> dict:
    """The render_smoke inputs (see the module docstring), rejection-sampled for margins."""
    K0 = RENDER_KS[0]
    for _ in range(max_tries):
        z_stack = np.array([3.2, 3.7, 4.2, 4.7]) + rng.uniform(-0.1, 0.1, 4)
        centre = np.array([11.3, 9.2]) + rng.uniform(-0.3, 0.3, 2)
        uv = centre + rng.uniform(-0.25, 0.25, (4, 2))
        stack = _from_pixels(uv[:, 0], uv[:, 1], z_stack, K0)
        z_rest = rng.uniform(2.5, 6.0, 3)
        rest = _from_pixels(rng.uniform(4, 20, 3), rng.uniform(3, 17, 3), z_rest, K0)
        means = np.concatenate([_cam_to_world(np.concatenate([stack, rest]), 0),
                                _cam_to_world(np.array([[1.05 * 4.3, 0.1, 4.3]]), 1)])
        wide = (3.0 * z_stack / K0[0, 0])[:, None]          # about 3 px standard deviation
        scales = np.concatenate([wide * rng.uniform(0.8, 1.2, (4, 3)),
                                 rng.uniform(0.1, 0.4, (4, 3))])
        scene = dict(means=means, quats=rng.standard_normal((8, 4)), scales=scales,
                     opacities=np.concatenate([rng.uniform(0.95, 0.99, 4),
                                               rng.uniform(0.3, 0.85, 4)]),
                     colors=rng.uniform(0, 1, (8, 3)), background=rng.uniform(0, 1, 3))
        if _scene_margins(scene)["ok"]:
            return scene
    raise RuntimeError("render_scene: no scene with the margins found")


def _scene_margins(scene) -> dict:
    """Every margin of the module docstring over both cameras, and whether they hold."""
    res = dict(skip=np.inf, stop=np.inf, clamp=np.inf, radius=np.inf, jac_clamp=np.inf,
               cut=np.inf, depth=np.inf, n_stopped=0, n_clamped=0, kept=[])
    for v in range(len(RENDER_KS)):
        args = (scene["means"], scene["quats"], scene["scales"], RENDER_VIEWMATS[v],
                RENDER_KS[v], RENDER_WIDTH, RENDER_HEIGHT)
        pm = projection_margins(*args)
        proj, _ = project_forward(*args)
        mg = pair_margins(proj.means2d, proj.conics, scene["opacities"], proj.depths,
                          proj.radii, RENDER_WIDTH, RENDER_HEIGHT)
        for k in ("skip", "stop", "clamp"):
            res[k] = min(res[k], mg[k])
        for k in ("radius", "cut", "depth"):
            res[k] = min(res[k], pm[k])
        res["jac_clamp"] = min(res["jac_clamp"], pm["clamp"])
        res["n_stopped"] += mg["n_stopped"]
        res["n_clamped"] += mg["n_clamped"]
        res["kept"].append(pm["n_kept"])
    res["ok"] = (min(res["skip"], res["stop"], res["clamp"], res["radius"], res["depth"])
                 >= MIN_MARGIN and res["jac_clamp"] >= 1e-2 and res["cut"] >= 0.05
                 and res["n_stopped"] > 0 and res["n_clamped"] == 0 and res["kept"] == [8, 7])
    return res


def _render(a: dict, dtype):
    """render() of the stored arrays ``a`` in ``dtype`` (float64 or float32)."""
    if float(a["input.eps2d"]) != 0.3:
        raise ValueError("render_smoke: render() has no eps2d argument, its projection uses 0.3")
    f = lambda k: np.asarray(a[k], dtype)                      # noqa: E731
    W, H = int(a["input.width"]), int(a["input.height"])
    vms, Ks = f("input.viewmats"), f("input.Ks")
    means, quats, scales = f("input.means"), f("input.quats"), f("input.scales")
    out, cache = render(means, quats, scales, f("input.opacities"), f("input.colors"), vms, Ks,
                        W, H, f("input.background"), backend="numpy",
                        near=float(a["input.near"]), far=float(a["input.far"]))
    return out, cache, (means, quats, scales, vms, Ks, W, H)


def _render_case(a: dict, dtype=np.float64) -> dict:
    out, cache, (means, quats, scales, vms, Ks, W, H) = _render(a, dtype)
    g = render_backward(*(np.asarray(a[f"cotangent.{k}"], dtype)
                          for k in ("semantic", "depth", "alpha")), cache)
    n, inter = means.shape[0], []
    for v, idx in enumerate(cache.kept):
        # the same rows as render() projects, scattered back to all N (culled rows 0)
        proj, _ = project_forward(means[idx], quats[idx], scales[idx], vms[v], Ks[v], W, H,
                                  near=float(a["input.near"]), far=float(a["input.far"]))
        full = {k: np.zeros((n,) + getattr(proj, k).shape[1:])
                for k in ("means2d", "conics", "depths", "radii")}
        for k in full:
            full[k][idx] = getattr(proj, k)
        inter += [(f"cam{v}.{k}", full[k]) for k in full]
        inter.append((f"cam{v}.T_final", cache.composite[v].T_final))
    keep = lambda k: {name[len(k) + 1:]: arr for name, arr in a.items()   # noqa: E731
                      if name.startswith(k + ".")}
    return case_arrays(inputs=keep("input"), cotangents=keep("cotangent"), intermediates=inter,
                       outputs={"semantic": out.semantic, "depth": out.depth, "alpha": out.alpha},
                       grad_inputs={"means": g.dmeans, "quats": g.dquats, "scales": g.dscales,
                                    "opacities": g.dopacities, "colors": g.dcolors})


@register("render_smoke", eqs=[1, 2, 3, 4, 5], seed=501,
          float32={"output.*": (2e-5, 1e-6), "intermediate.*": (5e-6, 1e-6),
                   "grad.*": (5e-5, 2e-5)})
def render_smoke_case(rng):
    """render() + render_backward() of 8 Gaussians in 2 cameras of 24x20 px, C = 3
    (projection, tiles, compositing; Eq. 1-5), gradients to means, quats, scales,
    opacities, colours."""
    scene = render_scene(rng)
    mg = _scene_margins(scene)
    if not mg["ok"]:                                   # render_scene guarantees it
        raise AssertionError(f"render_smoke: margins violated: {mg}")
    V, H, W, C = 2, RENDER_HEIGHT, RENDER_WIDTH, 3
    a = {f"input.{k}": v for k, v in scene.items()}
    a.update({"input.viewmats": RENDER_VIEWMATS.copy(), "input.Ks": RENDER_KS.copy(),
              "input.width": np.array(float(W)), "input.height": np.array(float(H)),
              "input.near": np.array(0.01), "input.far": np.array(1e10),
              "input.eps2d": np.array(0.3),
              "cotangent.semantic": rng.standard_normal((V, H, W, C)),
              "cotangent.depth": rng.standard_normal((V, H, W)),
              "cotangent.alpha": rng.standard_normal((V, H, W))})
    return _render_case(a)


def _render_forward(a: dict) -> dict:
    out, _, _ = _render(a, np.float64)
    return {"semantic": out.semantic, "depth": out.depth, "alpha": out.alpha}


def _projection_aa(a: dict, dtype=np.float64, backward: bool = True):
    f = lambda k: np.asarray(a[k], dtype)                      # noqa: E731
    out, cache = project_forward(f("input.means"), f("input.quats"), f("input.scales"),
                                 f("input.viewmat"), f("input.K"), int(a["input.width"]),
                                 int(a["input.height"]), near=float(a["input.near"]),
                                 far=float(a["input.far"]), eps2d=float(a["input.eps2d"]),
                                 antialiased=True)
    if not backward:
        return out, cache, None
    cot = ProjectedCotangents(*(np.asarray(a[f"cotangent.{k}"], dtype) for k in
                                ("means2d", "conics", "depths", "compensation")))
    return out, cache, project_backward(cot, cache)


def _projection_aa_case(a: dict, dtype=np.float64) -> dict:
    out, cache, g = _projection_aa(a, dtype)
    keep = lambda k: {name[len(k) + 1:]: arr for name, arr in a.items()   # noqa: E731
                      if name.startswith(k + ".")}
    return case_arrays(
        inputs=keep("input"), cotangents=keep("cotangent"),
        intermediates=[("R", cache.cov_cache.R), ("covars", cache.covars),
                       ("means_cam", cache.means_cam), ("covars_cam", cache.covars_cam),
                       ("J", cache.J), ("covars2d", cache.covars2d),
                       ("covars2d_blur", cache.covars2d_blur)],
        outputs={"means2d": out.means2d, "conics": out.conics, "depths": out.depths,
                 "radii": out.radii.astype(np.float64), "compensation": out.compensation},
        grad_inputs={"means": g.dmeans, "quats": g.dquats, "scales": g.dscales,
                     "viewmat": g.dviewmat})


@register("projection_antialiased", eqs=[3], seed=302,
          float32={"output.*": (1e-5, 1e-6), "intermediate.*": (2e-5, 5e-6),
                   "grad.*": (1e-5, 5e-6)})
def projection_antialiased_case(rng):
    """Eq. 3 in gsplat's antialiased mode: 6 Gaussians (one clamped, one culled), with the
    compensation output and its cotangent, all gradients."""
    means, quats, scales = projection_scene(rng)
    n = means.shape[0]
    scalar = lambda v: np.array(float(v))                     # noqa: E731
    a = {"input.means": means, "input.quats": quats, "input.scales": scales,
         "input.viewmat": CAMERA_VIEWMAT.copy(), "input.K": CAMERA_K.copy(),
         "input.width": scalar(64), "input.height": scalar(48), "input.near": scalar(0.01),
         "input.far": scalar(1e10), "input.eps2d": scalar(0.3),
         "cotangent.means2d": rng.standard_normal((n, 2)),
         "cotangent.conics": rng.standard_normal((n, 3)),
         "cotangent.depths": rng.standard_normal(n),
         "cotangent.compensation": rng.standard_normal(n)}
    return _projection_aa_case(a)


def _projection_aa_forward(a: dict) -> dict:
    out, _, _ = _projection_aa(a, backward=False)
    return {k: getattr(out, k) for k in ("means2d", "conics", "depths", "compensation")}


# For the tests and for porters: RERUN[case](arrays, dtype) recomputes a case from its
# stored input.* / cotangent.* arrays in dtype; FORWARD[case](arrays) gives the outputs
# that pair with the cotangents (L = sum_k <output.k, cotangent.k>) for finite differences.
RERUN = {"render_smoke": _render_case, "projection_antialiased": _projection_aa_case}
FORWARD = {"render_smoke": _render_forward, "projection_antialiased": _projection_aa_forward}
