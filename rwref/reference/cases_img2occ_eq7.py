"""Reference case "img2occ_eq7" (Eq. 1-7): one Img2Occ step with the paper's loss alone.

The toy scene and model of ``img2occ_smoke`` (``rwref.img2occ.toy.toy_model(1)``: a
6 x 6 x 2 grid of 1 m voxels, V = 2 cameras of W x H = 20 x 16 px, 5 depth bins from 6 to
12 m, feat_channels 1, vox_channels 2, mlp_hidden 2, every parameter random; the camera
ring turned by 17 degrees, see below), with
``Img2OccObjective(model, class_weights=None, depth_weight=1)`` and every auxiliary
weight 0 (``rwref img2occ train --paper-loss``):

    L = L_sem + lambda L_dep,  lambda = input.depth_weight = 1                     (Eq. 7)
    L_sem = mean over the labelled pixels p of all cameras, pooled, of -log(S_p[t_p] + 1e-6)
            (S_p, Eq. 5, is already a probability vector over the 18 channels: no softmax
            here; no class weights)
    L_dep = mean over the cameras v of [1 - Pearson r(D_v, d_v) over v's labelled pixels]
            (Eq. 6; D_v the accumulated depth of Eq. 4, not divided by the alpha)
Labelled pixels: sem2d != 255 and depth2d > 0 (intermediate supervision_mask).
Pitfalls and what they give: a per-camera mean of L_sem (weights the cameras' pixel
counts differently), a softmax over S (S is already normalised: a different loss), log
without the 1e-6, one Pearson r over both cameras' pixels pooled, D / A for the depth,
the background of the semantic channels (one-hot "free", channel 17) replaced by 0.

Stored: input.images (V, H, W, 3) (uint8 values), input.K (V, 3, 3), input.cam_to_ego
(V, 4, 4) (camera -> ego; the viewmats are its inverse, OpenCV axes), input.sem2d (V, H, W),
input.depth2d (V, H, W) (0 = none), input.depth_weight; param.<name> (every parameter);
cotangent.loss = 1; intermediates as img2occ_smoke's (x, encoder_out, depth_probs,
density_logit, sem_logits, anchor_features, seen_count, scale, per camera the frustum's
anchor_index / opacity / colour, supervision_mask); output.semantic (V, H, W, 18),
.depth, .alpha (V, H, W), .loss, .loss_sem, .loss_dep; grad.param.<name> for all.
The cameras: img2occ_smoke's ring turned by 17 degrees (:func:`toy_model_turned`: the
same grid and parameters; images and labels follow the cameras), because toy_model's
rig looks along the grid's x
axis and gives whole rows of voxel centres one camera z, whose compositing order is then
decided by the last bit of the computed depths (a port, in float32 or in float64 with
another operation order, blends them in another order: 1e-3 in S in float32).
Margins (asserted, over every pixel): every Gaussian-pixel pair >= 1.9e-3 relative from
the skip, far from the early stop (none stops) and the clamp, two Gaussians added at one
pixel >= 8e-3 apart in depth, every frustum anchor's opacity far from the liveness cut
o = 1/255. grad.param.sem2d.* are 0: that head feeds the auxiliary L_s2d only.
Float32, measured by running the model in float32 on the same inputs (rwref sums the loss
terms in float64): max relative error over the entries above 1 % of the largest of their
kind / max absolute error over the largest entry: outputs 5e-6 / 4e-7, intermediates
1.2e-5 / 4e-7, gradients 2.3e-5 / 6e-6; tolerances output.* (1e-5, 1e-6), intermediate.*
(5e-6, 5e-6), grad.* (5e-5, 5e-7), each passed with >= 4x headroom.
"""

from __future__ import annotations

import numpy as np

from ..img2occ.model import Img2Occ
from ..img2occ.objective import Img2OccObjective
from ..img2occ.toy import ToyScene, toy_inputs, toy_model, toy_spec
from ..splat.projection import project_forward

from .cases_render import MIN_MARGIN, pair_margins
from .registry import case_arrays, register

__all__ = ["eq7_margins", "toy_model_turned", "RERUN", "FORWARD"]

SEED = 1          # img2occ_smoke's grid and parameters
YAW0 = 197.0      # the camera ring, turned 17 degrees from toy_rig's 180 (toy_model_turned)


def _spec():
    return toy_spec(feat_channels=1, vox_channels=2, mlp_hidden=2)   # toy_model's default


def _objective(model):
    return Img2OccObjective(model, class_weights=None, depth_weight=1.0)


def eq7_margins(model, inputs, targets) -> dict:
    """Margins of one forward from the rasteriser's thresholds (``cases_render.pair_margins``:
    skip, stop, clamp, depth over the labelled pixels, <name>_all over all pixels) and of the
    anchors' opacities from the liveness cut (live)."""
    (_, _), cache = model.forward(inputs)
    geom = inputs.geometry
    H, W = geom.image_hw
    names = ("skip", "stop", "clamp", "depth")
    res = {k: np.inf for k in names + tuple(k + "_all" for k in names) + ("live",)}
    for v, cam in enumerate(cache.cameras):
        o = cam.anchors.opacity
        res["live"] = min(res["live"], float(np.abs(255.0 * o - 1.0).min()))
        idx = cam.idx[cam.live]
        quats = np.tile([1.0, 0.0, 0.0, 0.0], (idx.size, 1))
        proj, _ = project_forward(geom.centres[idx], quats, cam.anchors.sigma[cam.live],
                                  geom.viewmats[v], geom.Ks[v], W, H)
        args = (proj.means2d, proj.conics, o[cam.live], proj.depths, proj.radii, W, H)
        labelled = pair_margins(*args, pixels=np.nonzero(targets.mask[v]))
        every = pair_margins(*args)
        for k in names:
            res[k] = min(res[k], labelled[k])
            res[k + "_all"] = min(res[k + "_all"], every[k])
    return res


def toy_model_turned(seed: int = SEED, yaw0_deg: float = YAW0):
    """``rwref.img2occ.toy.toy_model(seed)`` with the camera ring turned to ``yaw0_deg``.

    toy_model's rig (yaw 180) looks along the grid's x axis, so each row of voxel centres
    across the view has one camera z: their order in the compositor is decided by the last
    bit of the computed depths, and a port (float32, or float64 with another operation
    order) blends them in another order. Turned by 17 degrees, the depths of any two
    Gaussians added at one pixel differ by >= 8e-3 relative. The grid and the parameters
    are those of the same seed; the images and labels follow the turned cameras.
    """
    return toy_model(seed, _spec(), yaw0_deg=yaw0_deg)


def _case(a: dict, dtype=np.float64, model=None, inputs=None, targets=None) -> dict:
    if model is None:
        model, inputs, targets = _rebuild(a, dtype)
    obj = _objective(model)
    values, vout, maps, cache = obj.run(inputs, targets)
    _, grads = obj.backward(float(a["cotangent.loss"]), cache)
    fcache = cache.model
    inter = [("x", inputs.x), ("encoder_out", model.encoder.forward(inputs.x)[0]),
             ("depth_probs", fcache.volume.depth_probs),
             ("density_logit", vout.density_logit), ("sem_logits", vout.sem_logits),
             ("anchor_features", vout.features), ("seen_count", vout.count.astype(np.float64)),
             ("scale", model.anchors.scales(model.spec.voxel_size))]
    for v, cam in enumerate(fcache.cameras):
        probs = cam.anchors.probs
        colour = np.concatenate([probs, np.zeros((len(probs), 1), probs.dtype)], 1)
        inter += [(f"cam{v}.anchor_index", cam.idx.astype(np.float64)),
                  (f"cam{v}.opacity", cam.anchors.opacity), (f"cam{v}.colour", colour)]
    inter.append(("supervision_mask", targets.mask.astype(np.float64)))
    keep = lambda kind: {k[len(kind) + 1:]: x for k, x in a.items()   # noqa: E731
                         if k.startswith(kind + ".")}
    return case_arrays(
        inputs=keep("input"), params=keep("param"), cotangents=keep("cotangent"),
        intermediates=inter,
        outputs={"semantic": maps.semantic, "depth": maps.depth, "alpha": maps.alpha,
                 "loss": np.array(values.total), "loss_sem": np.array(values.sem),
                 "loss_dep": np.array(values.dep)},
        grad_params={name: grads[name] for name in model.params})


def _rebuild(a: dict, dtype):
    """The model, inputs and targets of the stored arrays, in ``dtype``."""
    spec = _spec()
    model = Img2Occ(np.random.default_rng(0), spec, dtype)
    for name in list(model.params):
        model.params[name] = np.asarray(a[f"param.{name}"], dtype).copy()
    scene = ToyScene(None, np.asarray(a["input.images"]).astype(np.uint8), a["input.K"],
                     a["input.cam_to_ego"], np.asarray(a["input.sem2d"]).astype(np.uint8),
                     np.asarray(a["input.depth2d"]).astype(np.float32), None)
    inputs, targets = toy_inputs(scene, spec, dtype)
    if float(a["input.depth_weight"]) != 1.0:
        raise ValueError("img2occ_eq7: depth_weight is 1 (the paper's Eq. 7)")
    return model, inputs, targets


@register("img2occ_eq7", eqs=[1, 2, 3, 4, 5, 6, 7], seed=SEED,
          float32={"output.*": (1e-5, 1e-6), "intermediate.*": (5e-6, 5e-6),
                   "grad.*": (5e-5, 5e-7)})
def img2occ_eq7_case(rng):
    """One Img2Occ step (toy scene, 2 cameras, 6x6x2 voxels) with Eq. 7 alone
    (L_sem + L_dep, no class weights, no auxiliary terms), all parameter gradients."""
    spec, model, inputs, targets, scene = toy_model_turned(SEED, YAW0)
    mg = eq7_margins(model, inputs, targets)
    if min(mg.values()) < MIN_MARGIN:
        raise AssertionError(f"img2occ_eq7: margins violated: {mg}")
    a = {"input.images": scene.images.astype(np.float64), "input.K": scene.K,
         "input.cam_to_ego": scene.cam_to_ego, "input.sem2d": scene.sem2d.astype(np.float64),
         "input.depth2d": scene.depth2d.astype(np.float64), "input.depth_weight": np.array(1.0),
         "cotangent.loss": np.array(1.0)}
    a.update({f"param.{k}": np.array(v, np.float64) for k, v in model.params.items()})
    return _case(a, np.float64, model, inputs, targets)


def _forward(a: dict) -> dict:
    model, inputs, targets = _rebuild(a, np.float64)
    return {"loss": np.array(_objective(model).forward(inputs, targets)[0])}


# RERUN[case](arrays, dtype): the case recomputed from its stored arrays in dtype;
# FORWARD[case](arrays): the outputs paired with the cotangents, for finite differences.
RERUN = {"img2occ_eq7": lambda a, dtype=np.float64: _case(a, dtype)}
FORWARD = {"img2occ_eq7": _forward}
