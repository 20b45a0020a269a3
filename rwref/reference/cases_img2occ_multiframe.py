"""Reference case "img2occ_multiframe" (Eq. 6-7 on the cameras of neighbouring keyframes).

Multi-frame 2D labels (``rwref.img2occ.multiframe``): the Gaussians predicted for keyframe
t, which live in frame t's ego frame, are rendered into the camera of keyframes t-1 and
t+1 and scored with Eq. 6-7 against those frames' own 2D labels. This case pins the two
things a port gets wrong: the pose composition and the loss pooled over the neighbour
cameras.

    camera -> ego_t  = E_t^-1 E_s C_s,   viewmat_s = (E_t^-1 E_s C_s)^-1     (intermediate.01)
    (S_s, D_s, A_s)  = render(mu, q, sigma, o_s, c_s; viewmat_s, K)           Eq. 1-5
    L_nb = L_sem + lambda L_dep                                               Eq. 7
    L_sem = class-weighted mean over the supervising pixels of both cameras, pooled, of
            -log(S_p[t_p] + 1e-6) (weights w[t_p] / sum w)
    L_dep = mean over the two cameras of [1 - Pearson r(D_s, d_s)] (Eq. 6, D not / A)

E_t, E_s are ego -> global poses, C_s the camera -> ego_s transform (one camera, OpenCV
axes: x right = ego -y, y down = ego -z, z = ego x), K its intrinsics. Frame t-1 is 1 m
behind and turned 0.05 rad, frame t+1 1.2 m ahead and 0.2 m to the right. The 5
Gaussians stand 6-9 m ahead of frame t; each camera has its own opacities and colours
(the model decodes them per camera). Pitfalls and the key that shows them first: the
inverse pose (E_s^-1 E_t C_s, or the transpose of a rotation where its inverse belongs)
-> intermediate.01.viewmats; a per-camera mean of L_sem -> output.loss_sem; one Pearson r
over both cameras' pixels -> output.loss_dep.

The supervising pixels (input.mask, 0/1) are those where a camera's alpha exceeds 0.25
(the labels there are random classes 0-2, the depths the rendered ones with +-10 %
noise); in training they come from ``neighbour_targets``, which also drops the pixels of
moving objects (``tests/img2occ/test_multiframe.py`` tests that rule). Margins (asserted
on every supervising pixel of both cameras): every Gaussian-pixel pair >= 1e-3 relative
from the skip, the early stop and the clamp, integer radii >= 1e-3 px from a jump, two
Gaussians at one camera >= 1e-3 apart in depth.
Float32, measured by rerunning the case in float32 from its stored inputs: max relative
error over the entries above 1 % of the largest of their kind / max absolute error:
outputs 8e-8 / 1.7e-7, intermediates 3.5e-6 / 3.3e-6 (depths of 6-9 m), gradients
1.3e-5 / 4.2e-7; tolerances output.* (1e-6, 1e-6), intermediate.* (2e-5, 1e-5), grad.*
(6e-5, 2e-6), each passed with >= 4x headroom.

Case "img2occ_multiframe_md" is the same scene (its own seed) with the optional
scale-aware depth term on the neighbour cameras (``metric_depth_weight``, rwref's extra,
off by default in training):

    L_nb = L_sem + lambda L_dep + mu L_md,   L_md = (1/n) sum_p |D_p - d_p| / d_p

over the supervising pixels of both cameras, pooled (D the rendered depth, not / A). Its
margin: every supervising pixel >= 1e-3 relative from L_md's kink D = d. Pitfall: a
per-camera mean of L_md -> output.loss_md. It stores input.metric_depth_weight (mu) and
output.loss_md besides the keys below. Its float32 rerun, measured as below: outputs
8.6e-8 / 4.8e-8, intermediates 8.1e-6 / 1.1e-6, gradients 1.3e-5 / 1.9e-7, under the same
tolerances with >= 2.4x headroom.

Stored: input.K (1, 3, 3), input.cam_to_ego (1, 4, 4), input.ego_to_global_t (4, 4),
input.ego_to_global_s (2, 4, 4) (frames t-1, t+1), input.means (5, 3), input.quats (5, 4)
(w, x, y, z), input.scales (5, 3), input.opacities (2, 5), input.colors (2, 5, 4),
input.background (4,), input.labels (2, H, W) (255 = none), input.depth (2, H, W),
input.mask (2, H, W), input.class_weights (4,), input.depth_weight, input.width,
input.height; cotangent.loss = 1; intermediate viewmats (2, 4, 4) and per camera
semantic / depth / alpha; output.loss, .loss_sem, .loss_dep; grad.input.means, .quats,
.scales, .opacities, .colors.
"""

from __future__ import annotations

import numpy as np

from ..data.transforms import make_transform, quat_from_yaw, quat_to_rotmat
from ..img2occ.multiframe import (CameraGaussians, NeighbourTargets, multiframe_loss_backward,
                                      multiframe_loss_forward, neighbour_views, stack_views)
from ..img2occ.toy import toy_spec
from ..splat.projection import project_forward

from .cases_render import MIN_MARGIN, pair_margins, projection_margins
from .registry import case_arrays, register

__all__ = ["RERUN", "FORWARD", "multiframe_margins", "metric_depth_margin"]

H, W, FX = 16, 20, 16.0
IGNORE = 255
CLASS_WEIGHTS = np.array([0.5, 1.5, 1.0, 2.0])
DEPTH_WEIGHT = 0.7
# both cases' float32 tolerances (module docstring: measured headroom)
FLOAT32 = {"*": (2e-5, 1e-5), "output.*": (1e-6, 1e-6), "intermediate.*": (2e-5, 1e-5),
           "grad.*": (6e-5, 2e-6)}


def _camera():
    K = np.array([[[FX, 0, W / 2], [0, FX, H / 2], [0, 0, 1.0]]])
    R = np.array([[0, 0, 1.0], [-1, 0, 0], [0, -1, 0]])
    return K, make_transform(R, [0, 0, 1.0])[None]


def _poses():
    pose = lambda x, y, yaw: make_transform(quat_to_rotmat(quat_from_yaw(yaw)), [x, y, 0.0])  # noqa: E731
    e2g_t = pose(10.0, 5.0, 0.3)
    moves = [make_transform(quat_to_rotmat(quat_from_yaw(0.05)), [-1.0, 0.3, 0.0]),
             make_transform(np.eye(3), [1.2, -0.2, 0.0])]
    return e2g_t, np.stack([e2g_t @ m for m in moves])


def _views(a, dtype):
    spec = toy_spec(shape=(24, 24, 3), voxel_size=1.0, image_hw=(H, W), num_cameras=1)
    views = stack_views([neighbour_views(spec, a["input.K"], a["input.cam_to_ego"],
                                         a["input.ego_to_global_t"], e2g_s, offset)
                         for e2g_s, offset in zip(a["input.ego_to_global_s"], (-1, 1))])
    return views._replace(viewmats=views.viewmats.astype(dtype), Ks=views.Ks.astype(dtype))


def _forward_parts(a: dict, dtype):
    f = lambda k: np.asarray(a[k], dtype)                               # noqa: E731
    views = _views(a, dtype)
    cams = [CameraGaussians(f("input.means"), f("input.quats"), f("input.scales"),
                            f("input.opacities")[u], f("input.colors")[u]) for u in range(2)]
    mask = a["input.mask"] > 0.5
    targets = NeighbourTargets(a["input.labels"].astype(np.int64), f("input.depth"), mask,
                               np.zeros_like(mask))
    mu = float(a.get("input.metric_depth_weight", 0.0))     # only the _md case stores it
    out, cache = multiframe_loss_forward(cams, views, targets, f("input.background"),
                                         f("input.class_weights"), float(a["input.depth_weight"]),
                                         backend="numpy", metric_depth_weight=mu)
    return views, out, cache


def _case(a: dict, dtype=np.float64) -> dict:
    views, out, cache = _forward_parts(a, dtype)
    grads = multiframe_loss_backward(float(a["cotangent.loss"]), cache)
    inter = [("viewmats", views.viewmats)]
    for u in range(2):
        inter += [(f"cam{u}.semantic", out.semantic[u]), (f"cam{u}.depth", out.depth[u]),
                  (f"cam{u}.alpha", out.alpha[u])]
    keep = lambda k: {n[len(k) + 1:]: v for n, v in a.items() if n.startswith(k + ".")}  # noqa: E731
    outputs = {"loss": np.float64(out.values.total), "loss_sem": np.float64(out.values.sem),
               "loss_dep": np.float64(out.values.dep)}
    if "input.metric_depth_weight" in a:
        outputs["loss_md"] = np.float64(out.values.md)
    return case_arrays(
        inputs=keep("input"), cotangents=keep("cotangent"), intermediates=inter,
        outputs=outputs,
        grad_inputs={"means": sum(g.dmeans for g in grads),
                     "quats": sum(g.dquats for g in grads),
                     "scales": sum(g.dscales for g in grads),
                     "opacities": np.stack([g.dopacities for g in grads]),
                     "colors": np.stack([g.dcolors for g in grads])})


def _forward(a: dict) -> dict:
    _, out, _ = _forward_parts(a, np.float64)
    return {"loss": np.float64(out.values.total)}


def multiframe_margins(a: dict) -> dict:
    """The smallest margins over both cameras' supervising pixels (module docstring)."""
    views = _views(a, np.float64)
    res = dict(skip=np.inf, stop=np.inf, clamp=np.inf, radius=np.inf, depth=np.inf,
               n_clamped=0)
    for u in range(2):
        args = (a["input.means"], a["input.quats"], a["input.scales"], views.viewmats[u],
                views.Ks[u], W, H)
        proj, _ = project_forward(*args)
        pm = projection_margins(*args)
        mg = pair_margins(proj.means2d, proj.conics, a["input.opacities"][u], proj.depths,
                          proj.radii, W, H, np.nonzero(a["input.mask"][u] > 0.5))
        for k in ("skip", "stop", "clamp"):
            res[k] = min(res[k], mg[k])
        res["radius"] = min(res["radius"], pm["radius"])
        res["depth"] = min(res["depth"], pm["depth"])
        res["n_clamped"] += mg["n_clamped"]
    res["ok"] = (min(res["skip"], res["stop"], res["clamp"], res["radius"], res["depth"])
                 >= MIN_MARGIN and res["n_clamped"] == 0)
    return res


def metric_depth_margin(a: dict) -> float:
    """The smallest |D - d| / d over the supervising pixels (L_md's kink is D = d)."""
    _, out, _ = _forward_parts(a, np.float64)
    m = a["input.mask"] > 0.5
    return float((np.abs(out.depth[m] - a["input.depth"][m]) / a["input.depth"][m]).min())


def _scene(rng, metric_depth_weight=None) -> dict:
    K, c2e = _camera()
    e2g_t, e2g_s = _poses()
    base = {"input.K": K, "input.cam_to_ego": c2e, "input.ego_to_global_t": e2g_t,
            "input.ego_to_global_s": e2g_s}
    for _ in range(200):
        n = 5
        x = rng.uniform(6, 9, n)
        means = np.stack([x, rng.uniform(-0.25, 0.25, n) * x, 1 + rng.uniform(-0.15, 0.15, n) * x], 1)
        col = rng.uniform(0.1, 1, (2, n, 4))
        col[..., 3] = 0
        col *= 0.9 / col.sum(-1, keepdims=True)
        a = dict(base)
        a.update({"input.means": means, "input.quats": rng.standard_normal((n, 4)),
                  "input.scales": rng.uniform(0.25, 0.6, (n, 3)),
                  "input.opacities": rng.uniform(0.3, 0.9, (2, n)), "input.colors": col,
                  "input.background": np.array([0.0, 0.0, 0.0, 1.0]),
                  "input.labels": np.full((2, H, W), float(IGNORE)),
                  "input.depth": np.zeros((2, H, W)), "input.mask": np.zeros((2, H, W)),
                  "input.class_weights": CLASS_WEIGHTS.copy(),
                  "input.depth_weight": np.array(DEPTH_WEIGHT),
                  "input.width": np.array(float(W)), "input.height": np.array(float(H)),
                  "cotangent.loss": np.array(1.0)})
        if metric_depth_weight is not None:
            a["input.metric_depth_weight"] = np.array(float(metric_depth_weight))
        _, out, _ = _forward_parts(a, np.float64)
        mask = out.alpha > 0.25
        a["input.mask"] = mask.astype(np.float64)
        a["input.labels"] = np.where(mask, rng.integers(0, 3, mask.shape), IGNORE).astype(np.float64)
        a["input.depth"] = np.where(mask, out.depth / np.maximum(out.alpha, 1e-9)
                                    * rng.uniform(0.9, 1.1, mask.shape), 0.0)
        if (mask.sum(axis=(1, 2)).min() >= 10 and multiframe_margins(a)["ok"]
                and (metric_depth_weight is None or metric_depth_margin(a) >= MIN_MARGIN)):
            return a
    raise RuntimeError("img2occ_multiframe: no scene with the margins found")


@register("img2occ_multiframe", eqs=[6, 7], seed=671, float32=FLOAT32)
def img2occ_multiframe_case(rng):
    """Eq. 6-7 on the cameras of keyframes t-1 and t+1: the poses composed into viewmats,
    5 Gaussians rendered into both (per-camera opacities and colours), the loss pooled over
    both cameras, and its gradients to every Gaussian parameter."""
    return _case(_scene(rng))


@register("img2occ_multiframe_md", eqs=[6, 7], seed=672, float32=FLOAT32)
def img2occ_multiframe_md_case(rng):
    """The img2occ_multiframe case with the scale-aware depth term L_md (weight 0.6) on the
    neighbour cameras too: the loss pooled over both cameras and its gradients."""
    return _case(_scene(rng, metric_depth_weight=0.6))


# RERUN[case](arrays, dtype): the case recomputed from its stored arrays in dtype;
# FORWARD[case](arrays) -> {"loss"}: what the cotangent pairs with (finite differences).
RERUN = {"img2occ_multiframe": _case, "img2occ_multiframe_md": _case}
FORWARD = {"img2occ_multiframe": _forward, "img2occ_multiframe_md": _forward}
