"""Warming up the image encoder on the 2D labels before the end-to-end training.

The paper's image backbone arrives pretrained (a Swin Transformer, and BEVStereo4D's
depth net trained on LiDAR depth). Ours starts from scratch, and inside the full
model it gets one sample's gradient per ~1.3 s step, most of which is spent on the
3D head and the rendering. So ``rwref train img2occ`` first trains the encoder alone
for ``encoder_steps`` steps, on the two auxiliary 2D terms of ``auxiliary_losses.py`` that
need no 3D part at all:

    L_warm = L_dn(depth logits, LiDAR depth of each feature pixel)
             + L_s2d(sem2d head(context features), LiDAR class of each feature pixel)

(the soft-binned depth cross-entropy and the class-weighted 2D cross-entropy, with
the training's class weights). One step costs the encoder's forward and backward
only (~0.1 s at the tiny preset), so the warm-up sees every training sample a few
times for the price of ~100 end-to-end steps. The same 2D labels as training are
used; nothing 3D is read. The end-to-end run then starts from the warmed-up
encoder and 2D semantic head (the 3D head and the anchors start from their
initialisation, as before).

The warm-up is a run of its own inside RUN_DIR (``encoder_checkpoint.npz``, the
usual ``TrainLoop``: progress bar, checkpoints, exact resume), so an interrupted
warm-up resumes where it stopped, and a finished one is not repeated. Its
parameters are the encoder's and the 2D head's, under the model's names.

Shapes: as in ``Img2OccObjective`` (images (V, 5, H, W), depth logits
(V, D, H/4, W/4), 2D semantic logits (V, 17, H/4, W/4)).
"""

from __future__ import annotations

import os

import numpy as np

from ..config import IMG2OCC_ENCODER_SCHEDULE, cosine_schedule
from ..nn.cross_entropy import cross_entropy_nd_backward, cross_entropy_nd_forward
from ..nn.module import prefix_grads
from ..nn.optim import AdamW
from ..nn.training import TrainLoop
from .auxiliary_losses import depth_distribution_loss_backward, depth_distribution_loss_forward
from .blocks import conv_module_backward
from .geometry import image_tensor
from .inputs import IGNORE, load_2d_sample

__all__ = ["ENCODER_CHECKPOINT", "WARMUP_PREFIXES", "warmup_params", "warmup_loss",
           "warmup_encoder"]

ENCODER_CHECKPOINT = "encoder_checkpoint.npz"
WARMUP_PREFIXES = ("encoder.", "sem2d.")


def warmup_params(model) -> dict:
    """The model's encoder and 2D-head parameters (the same arrays, not copies)."""
    return {k: v for k, v in model.params.items() if k.startswith(WARMUP_PREFIXES)}


def warmup_loss(model, x, depth_fm, sem_fm, class_weights=None, backward: bool = True):
    """-> (L_dn, L_s2d, grads of ``warmup_params``) for one sample's images x (V, 5, H, W)
    and feature-pixel targets depth_fm (V, Hf, Wf), sem_fm (V, Hf, Wf) (IGNORE = none)."""
    Cf = model.spec.feat_channels
    enc, c_enc = model.encoder.forward(x)
    l_dn, c_dn = depth_distribution_loss_forward(enc[:, Cf:], depth_fm, model.spec.bins)
    s2d, c_s2d = model.sem2d.forward(np.ascontiguousarray(enc[:, :Cf]))
    w = None if class_weights is None else np.asarray(class_weights)[:s2d.shape[1]]
    l_s2d, c_ce = cross_entropy_nd_forward(s2d, sem_fm, IGNORE, w)
    if not backward:
        return float(l_dn), float(l_s2d), None
    dlogits = depth_distribution_loss_backward(1.0, c_dn)
    d, g = conv_module_backward(model.sem2d, cross_entropy_nd_backward(1.0, c_ce).dlogits, c_s2d)
    grads = prefix_grads("sem2d", g)
    _, g = model.encoder.backward(np.concatenate([d["dx"], dlogits], axis=1), c_enc,
                                  need_dx=False)
    grads.update(prefix_grads("encoder", g))
    return float(l_dn), float(l_s2d), grads


def _sample_arrays(model, train, i):
    """(uint8 images (V, H, W, 3), depth_fm, sem_fm) of training sample i: small to keep."""
    images, _, _, t = load_2d_sample(model.spec, train, i, model.dtype)
    return images, t.depth_fm, t.sem_fm


def warmup_encoder(model, train, out_dir, steps: int, lr: float, seed: int = 0,
                   class_weights=None, weight_decay: float = 0.01, progress: bool = True,
                   checkpoint_every: int = 100, decay=None,
                   stop_after: int | None = None) -> dict:
    """Train ``warmup_params(model)`` in place for ``steps`` steps (or resume / skip a
    finished warm-up in ``out_dir``). -> {"steps", "history", "checkpoint"}.
    ``train``: a TinyDataset (``len``, ``cameras(i)``, ``labels2d(i)``).
    ``stop_after`` stops after that many more steps (tests of the resume)."""
    if steps < 1:
        raise ValueError(f"encoder_steps must be >= 1 to warm up, got {steps}")
    params = warmup_params(model)
    ckpt = os.path.join(os.fspath(out_dir), ENCODER_CHECKPOINT)
    optimizer = AdamW(params, lr=lr, weight_decay=weight_decay, decay=decay)
    sched = cosine_schedule(lr, steps, IMG2OCC_ENCODER_SCHEDULE)
    loop = TrainLoop(params, optimizer, sched.lr_at, ckpt, steps, checkpoint_every=checkpoint_every,
                     meta={"model": "img2occ_encoder_warmup", "total_steps": steps},
                     progress=progress)
    cache = {}          # decoded samples: the warm-up revisits each one several times

    def step_fn(step, rng):
        i = int(rng.integers(len(train)))
        if i not in cache:
            cache[i] = _sample_arrays(model, train, i)
        images, depth_fm, sem_fm = cache[i]
        l_dn, l_s2d, grads = warmup_loss(model, image_tensor(images, model.dtype), depth_fm,
                                         sem_fm, class_weights)
        return l_dn + l_s2d, grads, {"dn": l_dn, "s2d": l_s2d}

    rng = np.random.default_rng([seed, 2])
    loop.run(step_fn, rng, stop_after=stop_after)
    return {"steps": loop.step, "history": loop.history, "checkpoint": ckpt}
