"""rwref's auxiliary loss terms: on the same 2D labels as Eq. 6-7, not in the paper.

The paper trains with Eq. 7 alone, L_i2o = L_sem + L_dep (``losses.py``). rwref's
default objective adds the terms below, each times its weight (``objective.py``);
why each one is there, and what it changes, is in docs/paper-notes.md.

Auxiliary depth-distribution term (not in the paper's Eq. 7; docs/paper-notes.md).
The paper's backbone is a pretrained BEVStereo4D, whose depth net was trained on
LiDAR depth; ours starts from scratch, so the same 2D LiDAR depth labels also
supervise the lifting's per-pixel depth distribution directly (BEVDepth's loss).
At every feature pixel with a supervising depth d (``inputs.feature_depth``),
the target y is the hat interpolation of d onto the two nearest bins (d clipped
to the bin range), and with q = softmax(depth logits):

    L_dn = -(1/n) sum_pixels sum_b y_b log q_b,     dlogits = (q - y) / n

Weight ``depth_net_weight`` (default 1 in training). Eq. 7 alone needs this and
every other auxiliary weight at 0, no class weights and no encoder warm-up
(``--paper-loss``).

Metric depth term (not in the paper either; off by default, weight 0).
Pearson's r ignores the scale and offset of D, so it cannot say "this surface
is 2 m too far". The relative error of the rendered depth does:

    L_md = (1/n) sum_p |D_p - d_p| / d_p,     dD_p = sign(D_p - d_p) / (n d_p)

non-differentiable at D_p = d_p (the subgradient 0 is used there).

Ray-termination term (not in the paper; on by default with weight 3; DS-NeRF's
idea in splatting form). The compositing weights w_i = alpha_i T_i of a pixel are the
distribution of where its ray stops. With the rendered moments A = sum w_i (the
alpha), D = sum w_i z_i (Eq. 4) and D2 = sum w_i z_i^2 (a rendered channel whose
colour is each Gaussian's z^2), the expected squared relative error of the
stopping depth against the LiDAR depth d is

    e_p = sum_i w_i (z_i - d)^2 / d^2 = (D2 - 2 d D + d^2 A) / d^2 >= 0,
    L_term = (1/n) sum_p e_p,   dD2 = 1 / (n d^2),  dD = -2 / (n d),  dA = 1 / n.

It is small only when the weight sits at d: it penalises the semi-transparent
"fog" in front of a surface that Eq. 6-7 tolerate (any spread of the weights
costs), where L_md only sees the mean. Smooth everywhere.

Auxiliary 2D semantic term (not in the paper; on by default with weight 1). A 1x1 convolution maps
the encoder's context features to 17 class logits per feature pixel; its
cross-entropy against the class of the nearest supervising LiDAR point in the
pixel's 4 x 4 block (``inputs.feature_targets``; blocks without a point are
ignored), with the same class weights, is L_s2d (``rwref.nn.cross_entropy``).
It teaches the image encoder semantics directly, as the pretrained Swin of the
paper would bring them; the lifted features then carry the class to the voxels.

Free-space prior (not in the paper; docs/paper-notes.md). Only pixels with a LiDAR
return are supervised, and no LiDAR point lies in the sky or above the top beam, so
the voxels that only sky pixels see get no gradient from any term above and keep
whatever opacity the shared head gives them: a fog over the whole scene that the
3D labels then call occupied. A small mean-opacity penalty over the voxels some
camera sees (the sparsity prior of voxel radiance fields) lets them fall to free
while the supervised ones are held by the rendering terms. With the
view-independent opacity sigma_n = sigmoid(density_n) and the m seen voxels,

    L_fs = (1/m) sum_n sigma_n,     ddensity_n = sigma_n (1 - sigma_n) / m   (seen n)

Weight ``free_space_weight``. Smooth everywhere.


Shapes: depth logits (V, D, Hf, Wf), depth_fm (V, Hf, Wf) (feature pixels, 0 = no
label), depth / depth2 / alpha / depth_target (V, H, W), mask (V, H, W) bool,
density_logit and seen (X, Y, Z).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array, check_shape
from ..nn.activations import stable_sigmoid
from ..nn.cross_entropy import check_scalar_cotangent

__all__ = ["depth_distribution_loss_forward", "depth_distribution_loss_backward", "DepthDistCache",
           "metric_depth_loss_forward", "metric_depth_loss_backward", "MetricDepthCache",
           "termination_loss_forward", "termination_loss_backward", "TerminationCache",
           "free_space_loss_forward", "free_space_loss_backward", "FreeSpaceCache"]


class DepthDistCache(NamedTuple):
    q: np.ndarray          # (V, D, Hf, Wf) softmax of the logits
    y: np.ndarray          # (V, D, Hf, Wf) soft targets (0 at unlabelled pixels)
    n: int                 # labelled feature pixels


def depth_distribution_loss_forward(logits, depth_fm, bins):
    """L_dn: soft-binned cross-entropy of the depth logits (V, D, Hf, Wf) against depth_fm
    (V, Hf, Wf) (0 = no label). ``bins``: ``lifting.DepthBins``."""
    dims = check_array("depth_logits", logits, ("V", bins.count, "Hf", "Wf"))
    check_array("depth_fm", depth_fm, ("V", "Hf", "Wf"), dims)
    lab = depth_fm > 0
    x = np.clip((depth_fm - bins.d_min) / bins.step, 0, bins.count - 1)
    b = np.clip(np.floor(x), 0, bins.count - 2).astype(np.int64)
    t = (x - b) * lab
    y = np.zeros(logits.shape, logits.dtype)
    np.put_along_axis(y, b[:, None], ((1 - t) * lab)[:, None].astype(logits.dtype), axis=1)
    np.put_along_axis(y, b[:, None] + 1, t[:, None].astype(logits.dtype), axis=1)
    m = logits.max(axis=1, keepdims=True)
    logz = m + np.log(np.exp(logits - m).sum(axis=1, keepdims=True))
    logp = logits - logz
    n = int(lab.sum())
    loss = float(-(y * logp).sum() / n) if n else 0.0
    return logits.dtype.type(loss), DepthDistCache(np.exp(logp), y, n)


def depth_distribution_loss_backward(dloss, cache: DepthDistCache) -> np.ndarray:
    """dlogits = dloss (q - y) / n at labelled feature pixels, 0 elsewhere."""
    g = check_scalar_cotangent("dloss", dloss)
    if cache.n == 0:
        return np.zeros_like(cache.q)
    labelled = cache.y.sum(axis=1, keepdims=True) > 0
    return (g / cache.n) * (cache.q - cache.y) * labelled


class MetricDepthCache(NamedTuple):
    sign_over_d: np.ndarray   # (V, H, W) sign(D - d) / d at the masked pixels, 0 elsewhere
    n: int


def metric_depth_loss_forward(depth, depth_target, mask):
    """L_md: mean relative absolute error of the rendered depth over the masked pixels."""
    dims = check_array("depth", depth, ("V", "H", "W"))
    check_shape("depth_target", depth_target, ("V", "H", "W"), dims)
    check_shape("mask", mask, ("V", "H", "W"), dims)
    d = np.where(mask, depth_target, 1.0).astype(depth.dtype)
    if (d <= 0).any():
        raise ValueError("depth_target: supervising pixels need a depth > 0")
    err = np.where(mask, (depth - d) / d, 0.0)
    n = int(mask.sum())
    loss = float(np.abs(err).sum() / n) if n else 0.0
    return depth.dtype.type(loss), MetricDepthCache((np.sign(err) / d * mask).astype(depth.dtype), n)


def metric_depth_loss_backward(dloss, cache: MetricDepthCache) -> np.ndarray:
    """dD = dloss sign(D - d) / (n d) at the masked pixels."""
    g = check_scalar_cotangent("dloss", dloss)
    return (g / max(cache.n, 1)) * cache.sign_over_d


class TerminationCache(NamedTuple):
    inv_d: np.ndarray      # (V, H, W) 1 / d at the masked pixels, 0 elsewhere
    n: int


def termination_loss_forward(depth, depth2, alpha, depth_target, mask):
    """L_term from the rendered D, D2 = sum w z^2 and A (V, H, W) each; see above."""
    dims = check_array("depth", depth, ("V", "H", "W"))
    check_array("depth2", depth2, ("V", "H", "W"), dims)
    check_array("alpha", alpha, ("V", "H", "W"), dims)
    check_shape("depth_target", depth_target, ("V", "H", "W"), dims)
    check_shape("mask", mask, ("V", "H", "W"), dims)
    d = np.where(mask, depth_target, 1.0).astype(depth.dtype)
    if (d <= 0).any():
        raise ValueError("depth_target: supervising pixels need a depth > 0")
    e = (depth2 - 2 * d * depth + d * d * alpha) / (d * d)
    n = int(mask.sum())
    loss = float(np.sum(np.where(mask, e, 0.0)) / n) if n else 0.0
    return depth.dtype.type(loss), TerminationCache((mask / d).astype(depth.dtype), n)


def termination_loss_backward(dloss, cache: TerminationCache):
    """-> (ddepth, ddepth2, dalpha), each (V, H, W)."""
    g = check_scalar_cotangent("dloss", dloss) / max(cache.n, 1)
    inv = cache.inv_d
    return -2 * g * inv, g * inv * inv, g * (inv > 0)


class FreeSpaceCache(NamedTuple):
    dsigma: np.ndarray     # (X, Y, Z) sigma (1 - sigma) / m on seen voxels, 0 elsewhere


def free_space_loss_forward(density_logit, seen):
    """L_fs: mean view-independent opacity sigmoid(density) over the ``seen`` voxels."""
    dims = check_array("density_logit", density_logit, ("X", "Y", "Z"))
    check_shape("seen", seen, (dims["X"], dims["Y"], dims["Z"]))
    sig = stable_sigmoid(density_logit)
    seen = np.asarray(seen, bool)
    m = int(seen.sum())
    if m == 0:
        return density_logit.dtype.type(0.0), FreeSpaceCache(np.zeros_like(sig))
    loss = float(sig[seen].sum()) / m
    return density_logit.dtype.type(loss), FreeSpaceCache(sig * (1 - sig) * seen / m)


def free_space_loss_backward(dloss, cache: FreeSpaceCache) -> np.ndarray:
    """ddensity (X, Y, Z) = dloss sigma (1 - sigma) / m on the seen voxels."""
    return check_scalar_cotangent("dloss", dloss) * cache.dsigma
