"""Depth loss from the Pearson correlation of rendered and ground-truth depth (Eq. 6).

The paper writes L_dep = Corr(d_gt, d) = Cov(d_gt, d) / Var(d_gt, d). We read
"Corr" as the Pearson correlation coefficient r and the loss as 1 - r: a loss
must decrease as the correlation improves, and r itself would be maximised.
1 - r ignores the scale and offset of the rendered depth (it is invariant to
d -> a d + b with a > 0), which is why it suits depth rendered from a scene
whose metric scale is still being learnt. Derivation: ``docs/derivations/pearson.md``.

Shapes: pred (H, W) or (B, H, W) float (the rendered depth D of Eq. 4),
target the same shape (ground-truth depth from projected LiDAR), valid the
same shape, bool (pixels that have a LiDAR return). ``target`` may hold any
value, even NaN, at invalid pixels; those are never read.

Forward, per image b, over its n valid pixels:

    a_i = pred_i - mean(pred),    t_i = target_i - mean(target)
    cov = sum_i a_i t_i / n,      var_p = sum_i a_i^2 / n,   var_t = sum_i t_i^2 / n
    sp  = sqrt(var_p + eps),      st = sqrt(var_t + eps)
    r   = cov / (sp * st),        loss_b = 1 - r
    loss = mean of loss_b over the images that have n >= 2 valid pixels

Conventions (both are choices; the tests pin them):

* eps (default 1e-8, in squared depth units) sits *inside* the square roots.
  A constant image (var = 0) then has cov = 0, so r = 0 and loss_b = 1 exactly:
  defined, never NaN, and the value of "no correlation". By Cauchy-Schwarz
  |r| <= 1 still holds, so loss_b is in [0, 2]. For non-constant images the
  bias is about eps / (2 var): negligible for depth variances of ~1 m^2.
* An image with fewer than 2 valid pixels has no defined correlation. It
  contributes nothing: it is left out of the batch mean (as ignored entries
  are in the cross-entropy) and gets a zero gradient. If no image qualifies,
  the loss is 0 with a zero gradient.

Backward (per counted image, B_c = number of counted images):

    dr/dpred_i  = (1/n) * ( t_i / (sp st) - r a_i / sp^2 )     (valid i; 0 elsewhere)
    dpred_i     = -dloss / B_c * dr/dpred_i

The target gets no gradient: it is the label (projected LiDAR depth), a
constant of the training problem, not something the network produces.

The loss is smooth in pred for eps > 0 (no non-differentiable points).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array, check_finite, check_shape
from .cross_entropy import check_scalar_cotangent

__all__ = ["pearson_depth_loss_forward", "pearson_depth_loss_backward", "PearsonCache",
           "PearsonGrads", "DEFAULT_EPS"]

DEFAULT_EPS = 1e-8


class PearsonCache(NamedTuple):
    a: np.ndarray          # (B, H, W) centred pred, 0 at invalid pixels
    t: np.ndarray          # (B, H, W) centred target, 0 at invalid pixels
    n: np.ndarray          # (B,) valid pixel counts
    sp: np.ndarray         # (B,) sqrt(var_p + eps)
    st: np.ndarray         # (B,) sqrt(var_t + eps)
    r: np.ndarray          # (B,) correlation (0 for images that are not counted)
    counted: np.ndarray    # (B,) bool, n >= 2
    squeeze: bool          # the input was (H, W)


class PearsonGrads(NamedTuple):
    dpred: np.ndarray


def pearson_depth_loss_forward(pred: np.ndarray, target: np.ndarray, valid: np.ndarray,
                               eps: float = DEFAULT_EPS):
    """1 - Pearson r between pred and target over valid pixels (Eq. 6).

    pred, target, valid: (H, W) or (B, H, W). Returns ``(loss, cache)``.
    """
    if not isinstance(pred, np.ndarray) or pred.ndim not in (2, 3):
        raise ValueError(f"pred: expected shape (H, W) or (B, H, W), got "
                         f"{getattr(pred, 'shape', type(pred).__name__)}")
    spec = ("B", "H", "W")[3 - pred.ndim:]
    dims = check_array("pred", pred, spec)
    check_array("target", target, spec, dims, finite=False)
    check_shape("valid", valid, spec, dims)
    if valid.dtype != bool:
        raise TypeError(f"valid: expected a bool mask, got dtype {valid.dtype}")
    check_finite("target (at valid pixels)", target[valid])
    if not (eps > 0 and np.isfinite(eps)):
        raise ValueError(f"eps: must be a finite number > 0 (it keeps constant images defined), got {eps}")

    squeeze = pred.ndim == 2
    if squeeze:
        pred, target, valid = pred[None], target[None], valid[None]
    vf = valid.astype(pred.dtype)
    n = vf.sum(axis=(1, 2))                                        # (B,)
    counted = n >= 2
    n_safe = np.maximum(n, 1.0)
    target0 = np.where(valid, target, 0.0).astype(pred.dtype)      # never read NaNs at invalid pixels

    mean_p = (pred * vf).sum(axis=(1, 2)) / n_safe
    mean_t = (target0 * vf).sum(axis=(1, 2)) / n_safe
    a = (pred - mean_p[:, None, None]) * vf
    t = (target0 - mean_t[:, None, None]) * vf
    cov = (a * t).sum(axis=(1, 2)) / n_safe
    sp = np.sqrt((a * a).sum(axis=(1, 2)) / n_safe + eps)
    st = np.sqrt((t * t).sum(axis=(1, 2)) / n_safe + eps)
    r = np.where(counted, cov / (sp * st), 0.0)

    n_counted = int(counted.sum())
    loss = np.sum(np.where(counted, 1.0 - r, 0.0)) / n_counted if n_counted else 0.0
    cache = PearsonCache(a, t, n_safe, sp, st, r, counted, squeeze)
    return pred.dtype.type(loss), cache


def pearson_depth_loss_backward(dloss, cache: PearsonCache) -> PearsonGrads:
    """dpred_i = -dloss / B_c * (1/n) (t_i / (sp st) - r a_i / sp^2) on valid pixels."""
    g = check_scalar_cotangent("dloss", dloss)
    a, t, n, sp, st, r, counted, squeeze = cache
    n_counted = int(counted.sum())
    dpred = np.zeros_like(a)
    if n_counted:
        e = (slice(None), None, None)               # broadcast (B,) over (H, W)
        dr = (t / (sp * st)[e] - r[e] * a / (sp * sp)[e]) / n[e]   # a, t are 0 off the mask
        dpred = (-g / n_counted) * dr * counted[e]
    return PearsonGrads(dpred[0] if squeeze else dpred)
