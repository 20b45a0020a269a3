"""The stage-2 loss of Eq. 20 with teacher forcing.

    L_{w, d_ego} = sum_t ( sum_j L_soft(z^_{j,0}^t, C(z_{j,0}^t)) + lambda_2 L_L2(d_ego(z^_0^t), p^t) )

Teacher forcing: a window of T frames is split into inputs (frames 0..T-2) and targets
(frames 1..T-1) by :func:`teacher_forcing`; the model's outputs at input frame t
(``model.py``: logits[:, t], disp[:, t]) are compared with target frame t, i.e. the true
frame t+1 of the window: its code indices and the displacement into it.

Our reduction (the paper writes sums; we normalise so the learning rate does not depend
on the grid size, the window length or the batch):

    L_tok = sum_{g=1..G} mean_{b, t, h, w} CE(logits[b, t, h, w, g, :], k'[b, t, g, h, w])
    L_ego = mean_{b, t kept} || disp[b, t] - p'[b, t] ||_2        (Euclidean distance, metres)
    L     = L_tok + lambda_2 L_ego

(k', p' the targets) i.e. per frame, the G groups are *summed* (each is its own softmax
head, as the sum over heads in Eq. 20), positions are averaged (OccWorld's cross-entropy
mean), and frames and windows are averaged. L_L2 is the mean Euclidean distance
(``rwref.nn.regression.l2_distance_forward``), the same quantity the planning L2 metric
reports. ``target_valid`` (B, T') drops displacement targets that do not exist.

Backward:  dlogits_g = (p_g - onehot) / N per group (N = B T' H W);
           ddisp[b, t] = lambda_2 (disp - p') / (|disp - p'| P), P kept targets, 0 if dropped.
Non-differentiable point: disp == p' exactly (the cone tip of the distance), where the
subgradient 0 is used.

Shapes: logits (B, T', H, W, G, K), disp (B, T', 2), target_indices (B, T', G, H, W) int,
target_disp (B, T', 2), target_valid (B, T') bool or None.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..nn.backend import resolve_ops
from ..core.checks import check_array, check_shape
from ..nn.cross_entropy import check_scalar_cotangent
from ..nn.regression import RegressionCache, l2_distance_backward, l2_distance_forward

__all__ = ["teacher_forcing", "world_loss_forward", "world_loss_backward", "WorldLossCache",
           "WorldLossParts"]


def teacher_forcing(indices, prev_disp, valid=None) -> tuple[dict, dict]:
    """Split a window (B, T, ...) into model inputs (frames 0..T-2) and targets (1..T-1).

    prev_disp[t] is the displacement into frame t; ``valid`` (B, T) says whether it exists
    (False at a scene's first frame). Unknown input displacements are fed as zeros.
    Returns ({"indices", "prev_disp"}, {"indices", "disp", "valid"}).
    """
    check_shape("indices", indices, ("B", "T", None, None, None))
    B, T = indices.shape[:2]
    if T < 2:
        raise ValueError(f"indices: teacher forcing needs windows of T >= 2 frames, got T={T}")
    check_array("prev_disp", prev_disp, (B, T, 2))
    valid = np.ones((B, T), bool) if valid is None else np.asarray(valid, bool)
    check_shape("valid", valid, (B, T))
    prev = np.where(valid[..., None], prev_disp, 0.0).astype(prev_disp.dtype, copy=False)
    return ({"indices": indices[:, :-1], "prev_disp": prev[:, :-1]},
            {"indices": indices[:, 1:], "disp": prev[:, 1:], "valid": valid[:, 1:]})


class WorldLossParts(NamedTuple):
    total: float
    tokens: float          # L_tok (sum over groups of the mean CE)
    ego: float             # L_ego (mean distance in metres)
    per_group: tuple       # CE of each group


class WorldLossCache(NamedTuple):
    ce: tuple              # rwref.nn.cross_entropy.CrossEntropyCache per group
    l2: RegressionCache | None
    keep: np.ndarray       # (B, T') bool, kept displacement targets
    logits_shape: tuple
    disp_shape: tuple
    lambda_ego: float
    kernel: str            # which cross-entropy ran ("numba" or its "numpy" reference)


def world_loss_forward(logits, disp, target_indices, target_disp, lambda_ego: float = 1.0,
                       target_valid=None, kernel: str = "numba"):
    """Eq. 20 (our reduction, see module docstring). Returns (WorldLossParts, cache).

    ``kernel``: the cross-entropy's implementation (``rwref.nn.backend``)."""
    ops = resolve_ops(kernel)
    dims = check_array("logits", logits, ("B", "T", "H", "W", "G", "K"))
    check_array("disp", disp, ("B", "T", 2), dims)
    check_shape("target_indices", target_indices, ("B", "T", "G", "H", "W"), dims)
    check_array("target_disp", target_disp, ("B", "T", 2), dims)
    if not np.isfinite(lambda_ego) or lambda_ego < 0:
        raise ValueError(f"lambda_ego: must be a finite number >= 0, got {lambda_ego}")
    B, T, H, W, G, K = logits.shape
    keep = np.ones((B, T), bool)
    if target_valid is not None:
        check_shape("target_valid", target_valid, (B, T), dims)
        keep = np.asarray(target_valid, bool).copy()
    ce_caches, per_group = [], []
    for g in range(G):
        lg = logits.reshape(-1, G, K)[:, g]                 # (N, K), a view (rows strided)
        tg = np.ascontiguousarray(target_indices[:, :, g]).reshape(-1)
        loss_g, c = ops.cross_entropy_forward(lg, tg)
        ce_caches.append(c)
        per_group.append(float(loss_g))
    l_tok = float(sum(per_group))
    l2_cache, l_ego = None, 0.0
    if keep.any():
        pred = disp[keep]                                    # (P, 2)
        tgt = target_disp[keep].astype(disp.dtype, copy=False)
        l_ego_arr, l2_cache = l2_distance_forward(pred, tgt)
        l_ego = float(l_ego_arr)
    total = l_tok + lambda_ego * l_ego
    return (WorldLossParts(total, l_tok, l_ego, tuple(per_group)),
            WorldLossCache(tuple(ce_caches), l2_cache, keep, logits.shape, disp.shape,
                           float(lambda_ego), kernel))


def world_loss_backward(dloss, cache: WorldLossCache) -> dict:
    """dloss scalar -> {"dlogits": like logits, "ddisp": like disp}."""
    g = check_scalar_cotangent("dloss", dloss)
    B, T, H, W, G, K = cache.logits_shape
    dtype = cache.ce[0].p.dtype
    ops = resolve_ops(cache.kernel)
    dlogits = np.empty(cache.logits_shape, dtype)              # every entry written below
    for gi, c in enumerate(cache.ce):
        dlogits[..., gi, :] = ops.cross_entropy_backward(g, c).dlogits.reshape(B, T, H, W, K)
    ddisp = np.zeros(cache.disp_shape, dtype)
    if cache.l2 is not None:
        ddisp[cache.keep] = l2_distance_backward(g * cache.lambda_ego, cache.l2).dpred
    return {"dlogits": dlogits, "ddisp": ddisp}
