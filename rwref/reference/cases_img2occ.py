"""Reference case "img2occ_smoke" (Eq. 1-7): one Img2Occ training step in float64.

The scene is the toy of ``rwref.img2occ.toy`` (seed 1): a 6 x 6 x 2 grid of 1 m
voxels (x, y in [-3, 3], z in [0, 2]), two cameras of 20 x 16 pixels looking
down at it from a ring turned 17 degrees off the grid's axes (so no two Gaussians
that meet at a pixel tie in depth), exact LiDAR-like labels on about half of the
hit pixels. The model is the gradcheck's (feat_channels 1, vox_channels 2, mlp_hidden 2, 5 depth bins
from 6 to 12 m; about 700 parameters), with every parameter random; every
Gaussian-pixel pair at a labelled pixel keeps a relative margin >= 1e-3 from
the rasterizer's thresholds and the depths of pairs at one pixel differ by >= 1e-3
relative (asserted when the case is built), so a float64 re-implementation lands on
the same side of every skip, clamp and depth order.

Stored (v2 key scheme, ``registry.py``):
  input.images (V, H, W, 3) (uint8 values), input.K, input.cam_to_ego,
  input.sem2d (255 = unlabelled), input.depth2d, input.class_weights (18,),
  input.depth_weight, input.depth_net_weight, input.metric_depth_weight,
  input.termination_weight, input.sem2d_weight; param.<name> (every parameter)
  intermediate.01.x (V, 5, H, W)           network input (geometry.image_tensor)
  intermediate.02.encoder_out (V, C + D, H/4, W/4), .03.depth_probs (V, D, H/4, W/4)
  .04.density_logit (X, Y, Z), .05.sem_logits (17, X, Y, Z), .06.anchor_features (w, X, Y, Z),
  .07.seen_count (X, Y, Z), .08.scale (3,)
  then per camera v: .cam<v>.anchor_index (M,) flat voxel indices in camera v's frustum,
  .cam<v>.opacity (M,), .cam<v>.colour (M, 18); last .supervision_mask (V, H, W)
  output.semantic (V, H, W, 18), output.depth (V, H, W), output.alpha (V, H, W)
  output.loss_total, output.loss_sem, output.loss_dep, output.loss_dn, output.loss_md,
  output.loss_term, output.loss_s2d (0-d)
  cotangent.loss = 1
  grad.param.<name>                        dL/d(parameter) for every parameter
  trajectory.loss (3,)                     L before each of 3 steps of clip-to-norm-1 +
                                           AdamW(lr 1e-3, betas (0.9, 0.999), eps 1e-8,
                                           weight decay 0.01 on ".W" parameters)

L = L_sem + 0.8 L_dep + 0.6 L_dn + 0.4 L_md + 0.7 L_term + 0.5 L_s2d with class
weights linspace(0.5, 2, 18) (``Img2OccObjective``; L_dn, L_md, L_term, L_s2d are
rwref's auxiliary terms, ``rwref/img2occ/auxiliary_losses.py``; every rendered depth is
>= 1e-3 relative from L_md's kink D = d).
"""

from __future__ import annotations

import numpy as np

from ..img2occ.objective import Img2OccObjective
from ..nn.optim import AdamW, clip_grad_norm, decays_weight

from .cases_img2occ_eq7 import YAW0, eq7_margins, toy_model_turned
from .cases_render import MIN_MARGIN
from .registry import case_arrays, register

SEED = 1          # the end-to-end gradcheck's scene and parameters


def _objective(model):
    return Img2OccObjective(model, class_weights=np.linspace(0.5, 2.0, 18), depth_weight=0.8,
                            depth_net_weight=0.6, metric_depth_weight=0.4,
                            termination_weight=0.7, sem2d_weight=0.5)


@register("img2occ_smoke", eqs=[1, 2, 3, 4, 5, 6, 7], seed=SEED,
          extra_tolerances={"trajectory": (1e-7, 1e-9)})
def img2occ_smoke_case(rng):
    """One Img2Occ training step (toy scene, 2 cameras, 6x6x2 voxels) in float64, all
    parameter gradients, and the loss over 3 AdamW steps."""
    # the turned ring: with toy_rig's yaw 180, rows of voxel centres tie in camera depth
    # and their compositing order would hang on the last bit (cases_img2occ_eq7.py)
    spec, model, inputs, targets, scene = toy_model_turned(SEED, YAW0)
    mg = eq7_margins(model, inputs, targets)
    if min(mg.values()) < MIN_MARGIN:
        raise AssertionError(f"img2occ_smoke: margins violated: {mg}")
    obj = _objective(model)
    values, vout, maps, cache = obj.run(inputs, targets)
    kink = np.abs(maps.depth - targets.depth)[targets.mask] / targets.depth[targets.mask]
    if kink.min() < MIN_MARGIN:       # L_md has a kink at D = d: stay off it
        raise AssertionError(f"img2occ_smoke: a rendered depth is {kink.min():.2e} from L_md's kink")
    _, grads = obj.backward(1.0, cache)
    fcache = cache.model
    inter = [("x", inputs.x),
             ("encoder_out", model.encoder.forward(inputs.x)[0]),
             ("depth_probs", fcache.volume.depth_probs),
             ("density_logit", vout.density_logit), ("sem_logits", vout.sem_logits),
             ("anchor_features", vout.features),
             ("seen_count", vout.count.astype(np.float64)),
             ("scale", model.anchors.scales(spec.voxel_size))]
    for v, cam in enumerate(fcache.cameras):
        probs = cam.anchors.probs
        inter += [(f"cam{v}.anchor_index", cam.idx.astype(np.float64)),
                  (f"cam{v}.opacity", cam.anchors.opacity),
                  (f"cam{v}.colour", np.concatenate([probs, np.zeros((len(probs), 1))], 1))]
    inter.append(("supervision_mask", targets.mask.astype(np.float64)))
    params0 = {name: np.array(value, np.float64) for name, value in model.params.items()}

    # three optimiser steps from the same start
    opt = AdamW(model.params, lr=1e-3, weight_decay=0.01,
                decay=decays_weight)
    traj = []
    for _ in range(3):
        loss, c = obj.forward(inputs, targets)
        traj.append(float(loss))
        _, g = obj.backward(1.0, c)
        clip_grad_norm(g, 1.0)
        opt.step(g)
    return case_arrays(
        inputs={"images": scene.images.astype(np.float64), "K": scene.K,
                "cam_to_ego": scene.cam_to_ego, "sem2d": scene.sem2d.astype(np.float64),
                "depth2d": scene.depth2d.astype(np.float64),
                "class_weights": np.linspace(0.5, 2.0, 18),
                "depth_weight": np.array(0.8), "depth_net_weight": np.array(0.6),
                "metric_depth_weight": np.array(0.4), "termination_weight": np.array(0.7),
                "sem2d_weight": np.array(0.5)},
        params=params0, cotangents={"loss": np.array(1.0)}, intermediates=inter,
        outputs={"semantic": maps.semantic, "depth": maps.depth, "alpha": maps.alpha,
                 "loss_total": np.array(values.total), "loss_sem": np.array(values.sem),
                 "loss_dep": np.array(values.dep), "loss_dn": np.array(values.dn),
                 "loss_md": np.array(values.md), "loss_term": np.array(values.term),
                 "loss_s2d": np.array(values.s2d)},
        grad_params={name: np.asarray(grads[name], np.float64) for name in model.params},
        trajectory={"loss": np.array(traj)})
