"""Reference cases for the losses: "cross_entropy" (Eq. 7/14/19/20), "lovasz_softmax"
(Eq. 19) and "pearson_loss" (Eq. 6). All float64.

Integer inputs (labels, ignore_index) and bool masks are stored as float64
arrays holding exact integers / 0-1 values, like every array of a case; cast
them back (``astype(int)`` / ``astype(bool)``) before calling your own loss.
Every loss is a scalar, so the cotangent ``cotangent.loss`` is a 0-d array and
``grad.input.<input>`` is d(cotangent * loss)/d<input>.
"""

from __future__ import annotations

import numpy as np

from ..nn.cross_entropy import cross_entropy_backward, cross_entropy_forward
from ..nn.lovasz import lovasz_class_terms, lovasz_softmax_backward, lovasz_softmax_forward
from ..nn.pearson import pearson_depth_loss_backward, pearson_depth_loss_forward

from .registry import case_arrays, register


def _scalar(v) -> np.ndarray:
    return np.array(float(v))


def _softmax(z: np.ndarray) -> np.ndarray:
    e = np.exp(z - z.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


@register("cross_entropy", eqs=[7, 14, 19, 20], seed=701)
def cross_entropy_case(rng):
    """Softmax cross-entropy, N=10, C=5, two ignored entries (ignore_index=-1) and class
    weights (PyTorch's weighted mean: sum w_t nll / sum w_t)."""
    n, c, ignore = 10, 5, -1
    logits = 2.0 * rng.standard_normal((n, c))
    targets = rng.integers(0, c, n)
    targets[[3, 7]] = ignore
    weights = rng.uniform(0.25, 2.0, c)
    dloss = float(rng.standard_normal())
    loss, cache = cross_entropy_forward(logits, targets, ignore, weights)
    g = cross_entropy_backward(dloss, cache)
    logp = logits - logits.max(1, keepdims=True)
    logp = logp - np.log(np.exp(logp).sum(1, keepdims=True))
    return case_arrays(
        inputs={"logits": logits, "targets": targets.astype(np.float64),
                "ignore_index": _scalar(ignore), "class_weights": weights},
        cotangents={"loss": _scalar(dloss)},
        intermediates=[("log_probs", logp), ("probs", cache.p),
                       ("weight_normalised", cache.w_norm)],   # w[n] / sum w, 0 where ignored
        outputs={"loss": _scalar(loss)},
        grad_inputs={"logits": g.dlogits})


@register("lovasz_softmax", eqs=[19], seed=702)
def lovasz_softmax_case(rng):
    """Lovász-softmax over softmax probabilities, N=12, C=4, classes="present"; class 3 is
    absent and entry 5 is ignored (ignore_index=255). Errors are kept >= 1e-3 apart (no
    ties), so the gradient is unique."""
    n, c, ignore = 12, 4, 255
    labels = np.array([0, 1, 2, 0, 1, 255, 2, 0, 1, 1, 0, 2])
    fg = labels[:, None] == np.arange(c)[None, :]
    while True:
        probs = _softmax(1.5 * rng.standard_normal((n, c)))
        e = np.abs(fg - probs)[labels != ignore]
        if np.diff(np.sort(e, axis=0), axis=0).min() > 1e-3 and e.min() > 1e-3:
            break
    dloss = float(rng.standard_normal())
    loss, cache = lovasz_softmax_forward(probs, labels, classes="present", ignore_index=ignore)
    g = lovasz_softmax_backward(dloss, cache)
    keep = labels != ignore
    errors_kept, _, class_losses, present = lovasz_class_terms(probs[keep], labels[keep])
    errors = np.zeros_like(probs)
    errors[keep] = errors_kept
    return case_arrays(
        inputs={"probs": probs, "labels": labels.astype(np.float64),
                "ignore_index": _scalar(ignore)},
        cotangents={"loss": _scalar(dloss)},
        intermediates=[("errors", errors),                 # |fg - p|, 0 on the ignored row
                       ("present", present.astype(np.float64)),
                       ("lovasz_grad", cache.gamma),       # g in original order; 0 for class 3
                       ("class_losses", class_losses)],    # per class, before the mean
        outputs={"loss": _scalar(loss)},
        grad_inputs={"probs": g.dprobs})


@register("pearson_loss", eqs=[6], seed=703)
def pearson_loss_case(rng):
    """1 - Pearson r depth loss, B=2 images of 6x5 with a valid mask (~70 %), eps=1e-8.
    The loss is computed with NaN in the target at invalid pixels (proof they are never
    read); the file stores 0 there, so it holds no NaN."""
    shape = (2, 6, 5)
    target = rng.uniform(2.0, 30.0, shape)
    pred = 0.4 * target + 3.0 * rng.standard_normal(shape) + 1.0
    valid = rng.random(shape) < 0.7
    target[~valid] = np.nan
    dloss = float(rng.standard_normal())
    loss, cache = pearson_depth_loss_forward(pred, target, valid)
    g = pearson_depth_loss_backward(dloss, cache)
    target_out = np.where(valid, target, 0.0)              # NaN-free copy for the file
    return case_arrays(
        inputs={"pred": pred, "target": target_out, "valid": valid.astype(np.float64),
                "eps": _scalar(1e-8)},
        cotangents={"loss": _scalar(dloss)},
        intermediates=[("pred_centred", cache.a),          # 0 off the mask
                       ("target_centred", cache.t),
                       ("sigma_pred", cache.sp),           # sqrt(var + eps), per image
                       ("sigma_target", cache.st),
                       ("r", cache.r)],
        outputs={"loss": _scalar(loss)},
        grad_inputs={"pred": g.dpred})
