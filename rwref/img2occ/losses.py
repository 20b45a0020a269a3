"""The Img2Occ training loss, Eq. 6-7: L_i2o = L_sem + L_dep on the rendered maps.

Semantic term (L_sem). The rendered semantic image S (Eq. 5, ``anchors.py``) is
already a probability vector over the 18 classes at every pixel, so the
cross-entropy is the negative log-likelihood of the label under S (no softmax
here; the softmax sits inside every Gaussian's colour). Over the labelled pixels
p with label t_p and weight w_p = class_weights[t_p] (1 without weights):

    L_sem = sum_p w_p * (-log(S_p[t_p] + eps)) / sum_p w_p              eps = 1e-6
    dS_p[t_p] = -dL w_p / (sum w) / (S_p[t_p] + eps),   0 for every other channel/pixel

eps keeps the loss finite where nothing is rendered yet (S_p = background =
one-hot free, so S_p[t_p] = 0 for a LiDAR label). The pixels of all cameras are
pooled (a mean over labelled pixels, as a batched cross-entropy).

Depth term (L_dep, Eq. 6). 1 - Pearson r between the rendered depth D (Eq. 4)
and the LiDAR depth, per camera image over its labelled pixels, averaged over
the images (``rwref.nn.pearson``).

Total (Eq. 7): L = L_sem + depth_weight * L_dep, depth_weight = 1 by default.
Smooth in S and D for eps > 0.

rwref adds auxiliary terms on the same 2D labels to this loss (not in the paper):
they live in ``auxiliary_losses.py``, and ``objective.py`` sums the weighted terms.
``LossValues`` names every term's value, so it is defined here, beside Eq. 7.

Shapes: semantic (V, H, W, 18), depth (V, H, W), labels (V, H, W) int,
depth_target (V, H, W), mask (V, H, W) bool, class_weights (18,) or None.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array, check_shape
from ..nn.cross_entropy import check_scalar_cotangent
from ..nn.pearson import pearson_depth_loss_backward, pearson_depth_loss_forward

__all__ = ["semantic_nll_forward", "semantic_nll_backward", "SemanticNllCache",
           "img2occ_loss_forward", "img2occ_loss_backward", "Img2OccLossCache", "LossValues",
           "PROB_EPS"]

PROB_EPS = 1e-6


class SemanticNllCache(NamedTuple):
    probs_at_label: np.ndarray   # (P,) S_p[t_p] of the labelled pixels
    index: tuple                 # (v, h, w, t) index arrays of the labelled pixels
    w_norm: np.ndarray           # (P,) w_p / sum w
    shape: tuple
    eps: float


def semantic_nll_forward(semantic, labels, mask, class_weights=None, eps: float = PROB_EPS):
    """L_sem: weighted mean of -log(S[label] + eps) over the masked pixels."""
    dims = check_array("semantic", semantic, ("V", "H", "W", "C"))
    check_shape("labels", labels, ("V", "H", "W"), dims)
    check_shape("mask", mask, ("V", "H", "W"), dims)
    if mask.dtype != bool:
        raise TypeError(f"mask: expected bool, got {mask.dtype}")
    if labels.dtype.kind not in "iu":
        raise TypeError(f"labels: expected integer classes, got {labels.dtype}")
    C = dims["C"]
    v, h, w = np.nonzero(mask)
    t = labels[v, h, w].astype(np.int64)
    if t.size and (t.min() < 0 or t.max() >= C):
        raise ValueError(f"labels: class {int(t[(t < 0) | (t >= C)][0])} at a labelled pixel is "
                         f"outside 0..{C - 1}")
    if class_weights is None:
        wt = np.ones(t.shape, np.float64)
    else:
        check_array("class_weights", class_weights, (C,))
        wt = np.asarray(class_weights, np.float64)[t]
    total = wt.sum()
    w_norm = wt / total if total > 0 else np.zeros_like(wt)
    pl = semantic[v, h, w, t]
    loss = float(np.sum(w_norm * -np.log(pl + eps)))
    return semantic.dtype.type(loss), SemanticNllCache(pl, (v, h, w, t),
                                                        w_norm.astype(semantic.dtype),
                                                        semantic.shape, eps)


def semantic_nll_backward(dloss, cache: SemanticNllCache) -> np.ndarray:
    """dsemantic (V, H, W, C): -dloss w_p / sum w / (S_p[t_p] + eps) at (p, t_p), else 0."""
    g = check_scalar_cotangent("dloss", dloss)
    d = np.zeros(cache.shape, cache.probs_at_label.dtype)
    v, h, w, t = cache.index
    d[v, h, w, t] = -g * cache.w_norm / (cache.probs_at_label + cache.eps)
    return d


class LossValues(NamedTuple):
    total: float
    sem: float
    dep: float
    dn: float = 0.0        # the auxiliary depth-distribution term (0 when it is off)
    md: float = 0.0        # the metric depth term (0 when it is off)
    term: float = 0.0      # the ray-termination term (0 when it is off)
    s2d: float = 0.0       # the auxiliary 2D semantic term (0 when it is off)
    fs: float = 0.0        # the free-space prior (0 when it is off)
    nb: float = 0.0        # Eq. 6-7 on the neighbour keyframes' cameras (multiframe.py)


class Img2OccLossCache(NamedTuple):
    sem: SemanticNllCache
    dep: tuple                   # PearsonCache
    depth_weight: float


def img2occ_loss_forward(semantic, depth, labels, depth_target, mask, class_weights=None,
                         depth_weight: float = 1.0):
    """Eq. 7. Returns ``(LossValues(total, sem, dep), Img2OccLossCache)``."""
    dims = check_array("depth", depth, ("V", "H", "W"))
    check_array("semantic", semantic, ("V", "H", "W", None), dims)
    check_shape("depth_target", depth_target, ("V", "H", "W"), dims)
    l_sem, c_sem = semantic_nll_forward(semantic, labels, mask, class_weights)
    l_dep, c_dep = pearson_depth_loss_forward(depth, depth_target.astype(depth.dtype), mask)
    total = float(l_sem) + depth_weight * float(l_dep)
    return (LossValues(total, float(l_sem), float(l_dep)),
            Img2OccLossCache(c_sem, c_dep, float(depth_weight)))


def img2occ_loss_backward(dloss, cache: Img2OccLossCache):
    """-> (dsemantic (V, H, W, 18), ddepth (V, H, W))."""
    g = check_scalar_cotangent("dloss", dloss)
    dsem = semantic_nll_backward(g, cache.sem)
    ddep = pearson_depth_loss_backward(g * cache.depth_weight, cache.dep).dpred
    return dsem, ddep
