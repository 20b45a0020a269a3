"""Softmax cross-entropy from logits, with ignored entries and class weights.

This is the "softmax loss" L_soft of Eq. 19 and Eq. 20, the semantic loss
L_sem of Eq. 7, and the reconstruction term of Eq. 14 (the negative
log-likelihood of a categorical decoder is exactly this cross-entropy).

Shapes: logits (N, C), targets (N,) integer class indices in [0, C),
class_weights (C,) or None. N is the number of classified entries (pixels,
voxels, tokens), C the number of classes.

Forward (log-softmax with the max subtracted, so exp never overflows):

    logp[n, c] = z[n, c] - max_c z[n, :] - log sum_k exp(z[n, k] - max_c z[n, :])
    nll[n]     = -logp[n, t_n]
    w[n]       = class_weights[t_n]  (1 without weights),  0 if t_n == ignore_index
    loss       = sum_n w[n] nll[n] / sum_n w[n]

This is PyTorch's convention for ``F.cross_entropy(weight=..., ignore_index=...,
reduction="mean")``: a *weighted* mean, normalised by the total weight of the
kept entries, not by their count. Without weights it is the plain mean over the
non-ignored entries. If every entry is ignored (or every kept entry has weight
0) the loss is defined as 0 with a zero gradient (PyTorch returns NaN there).

Backward (softmax p = exp(logp); onehot = e_{t_n}):

    dlogits[n, :] = dloss * w[n] / sum_m w[m] * (p[n, :] - onehot(t_n))

The loss is smooth in the logits (no non-differentiable points).

Logits with the class axis in position 1, (B, C, *spatial) with targets
(B, *spatial), as PyTorch and the voxel heads lay them out, go through
:func:`flatten_class_axis` (moves C last and flattens the rest to N) and the
gradient comes back with :func:`unflatten_class_axis`. The wrappers
:func:`cross_entropy_nd_forward` / :func:`cross_entropy_nd_backward` do both.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array, check_finite, check_shape

__all__ = ["cross_entropy_forward", "cross_entropy_backward", "CrossEntropyCache",
           "CrossEntropyGrads", "flatten_class_axis", "unflatten_class_axis",
           "cross_entropy_nd_forward", "cross_entropy_nd_backward", "CrossEntropyNdCache",
           "check_labels", "check_scalar_cotangent"]


class CrossEntropyCache(NamedTuple):
    p: np.ndarray          # (N, C) softmax of the logits
    targets: np.ndarray    # (N,) int, ignored entries included
    w_norm: np.ndarray     # (N,) w[n] / sum w (0 for ignored entries; all 0 if nothing kept)


class CrossEntropyGrads(NamedTuple):
    dlogits: np.ndarray


def check_labels(name: str, labels, n_classes: int, ignore_index=None, n: int | None = None) -> None:
    """Integer labels of shape (N,) in [0, n_classes), except entries equal to ``ignore_index``."""
    if not isinstance(labels, np.ndarray):
        raise TypeError(f"{name}: expected a numpy array, got {type(labels).__name__}")
    if labels.dtype.kind not in "iu":
        raise TypeError(f"{name}: expected integer class indices, got dtype {labels.dtype}")
    check_shape(name, labels, (n,))
    kept = labels if ignore_index is None else labels[labels != ignore_index]
    bad = (kept < 0) | (kept >= n_classes)
    if bad.any():
        value = kept[np.argmax(bad)]
        extra = "" if ignore_index is None else f" and is not ignore_index={ignore_index}"
        raise ValueError(f"{name}: label {value} is outside [0, {n_classes}){extra}")


def check_scalar_cotangent(name: str, value) -> float:
    """The cotangent of a scalar loss: a float or a 0-d array, finite."""
    arr = np.asarray(value)
    if arr.shape != ():
        raise ValueError(f"{name}: expected a scalar cotangent, got shape {arr.shape}")
    check_finite(name, arr)
    return float(arr)


def cross_entropy_forward(logits: np.ndarray, targets: np.ndarray, ignore_index: int | None = None,
                          class_weights: np.ndarray | None = None):
    """Mean (or class-weighted mean) softmax cross-entropy, Eq. 14/19/20.

    logits (N, C) float, targets (N,) int, class_weights (C,) >= 0 or None.
    Returns ``(loss, cache)`` with ``loss`` a scalar of the logits' dtype.
    """
    dims = check_array("logits", logits, ("N", "C"))
    check_labels("targets", targets, dims["C"], ignore_index, dims["N"])
    if class_weights is not None:
        check_array("class_weights", class_weights, ("C",), dims)
        if (class_weights < 0).any():
            raise ValueError("class_weights: weights must be >= 0, got "
                             f"{class_weights[np.argmax(class_weights < 0)]}")

    shifted = logits - logits.max(axis=1, keepdims=True)
    log_z = np.log(np.exp(shifted).sum(axis=1, keepdims=True))
    logp = shifted - log_z
    p = np.exp(logp)

    kept = np.ones(targets.shape, bool) if ignore_index is None else targets != ignore_index
    safe_t = np.where(kept, targets, 0)            # any valid index: the entry gets weight 0
    w = np.where(kept, 1.0 if class_weights is None else class_weights[safe_t], 0.0)
    total = w.sum()
    w_norm = w / total if total > 0 else np.zeros_like(w)   # all ignored: loss 0, no NaN

    nll = -logp[np.arange(len(targets)), safe_t]
    loss = np.sum(w_norm * nll)
    return logits.dtype.type(loss), CrossEntropyCache(p, targets, w_norm.astype(logits.dtype))


def cross_entropy_backward(dloss, cache: CrossEntropyCache) -> CrossEntropyGrads:
    """dlogits[n] = dloss * w[n] / sum w * (p[n] - onehot(t_n)). dloss scalar."""
    g = check_scalar_cotangent("dloss", dloss)
    p, targets, w_norm = cache
    dlogits = p * w_norm[:, None]
    kept = w_norm != 0
    rows = np.nonzero(kept)[0]
    dlogits[rows, targets[rows]] -= w_norm[rows]
    return CrossEntropyGrads(g * dlogits)


# ------------------------------------------------------------- class axis in position 1

def flatten_class_axis(x: np.ndarray, labels: np.ndarray | None = None):
    """(B, C, *spatial) -> (N, C) with N = B * prod(spatial); labels (B, *spatial) -> (N,).

    Row n of the result is the entry (b, *s) in C order (b slowest), the same
    order as ``labels.reshape(-1)``. Returns ``(x2, labels1)`` (labels1 is None
    when no labels are given). Works for logits and for probabilities.
    """
    if not isinstance(x, np.ndarray) or x.ndim < 2:
        raise ValueError(f"flatten_class_axis: expected an array (B, C, *spatial), got "
                         f"{getattr(x, 'shape', type(x).__name__)}")
    if labels is not None:
        want = (x.shape[0],) + x.shape[2:]
        if not isinstance(labels, np.ndarray) or labels.shape != want:
            raise ValueError(f"flatten_class_axis: labels must have shape {want} (B, *spatial) "
                             f"to match {x.shape}, got {getattr(labels, 'shape', None)}")
        labels = labels.reshape(-1)
    x2 = np.moveaxis(x, 1, -1).reshape(-1, x.shape[1])
    return x2, labels


def unflatten_class_axis(d2: np.ndarray, shape: tuple) -> np.ndarray:
    """Inverse of :func:`flatten_class_axis`: (N, C) -> ``shape`` = (B, C, *spatial)."""
    moved = (shape[0],) + tuple(shape[2:]) + (shape[1],)
    return np.moveaxis(d2.reshape(moved), -1, 1)


class CrossEntropyNdCache(NamedTuple):
    inner: CrossEntropyCache
    shape: tuple


def cross_entropy_nd_forward(logits: np.ndarray, targets: np.ndarray, ignore_index: int | None = None,
                             class_weights: np.ndarray | None = None):
    """Cross-entropy for logits (B, C, *spatial) and targets (B, *spatial)."""
    logits2, targets1 = flatten_class_axis(logits, targets)
    loss, cache = cross_entropy_forward(logits2, targets1, ignore_index, class_weights)
    return loss, CrossEntropyNdCache(cache, logits.shape)


def cross_entropy_nd_backward(dloss, cache: CrossEntropyNdCache) -> CrossEntropyGrads:
    g = cross_entropy_backward(dloss, cache.inner)
    return CrossEntropyGrads(unflatten_class_axis(g.dlogits, cache.shape))
