"""Regression losses: squared error, Euclidean distance, smooth-L1.

Eq. 20 applies "an L2 loss" L_L2 to the predicted ego displacement. Two
readings are common and both are here, named apart:

* :func:`mse_forward` — mean squared error over all M entries,
      loss = sum_m (pred_m - target_m)^2 / M                (PyTorch ``F.mse_loss``)
      dpred = dloss * 2 (pred - target) / M
  Smooth everywhere.

* :func:`l2_distance_forward` — mean Euclidean distance between points, the
  form OccWorld's planning loss uses for trajectories (and the L2 planning
  metric measures): pred, target (..., D), e.g. waypoints (T, 2),
      dist_k = || pred_k - target_k ||_2  for each of the P = prod(...) points
      loss   = sum_k dist_k / P
      dpred_k = dloss * (pred_k - target_k) / (dist_k * P)
  Non-differentiable where pred_k == target_k (dist_k = 0, the tip of the
  cone). There the backward returns the subgradient 0 (not NaN, as a naive
  x / |x| would).

* :func:`smooth_l1_forward` — the Huber-like loss with threshold beta > 0
  (PyTorch's ``F.smooth_l1_loss`` convention), per entry with x = pred - target:
      f(x) = 0.5 x^2 / beta     if |x| < beta
             |x| - 0.5 beta     otherwise
      df/dx = x / beta          if |x| < beta,   sign(x) otherwise
  The value and the first derivative are continuous at |x| = beta, but the
  second derivative jumps there (1/beta inside, 0 outside): |x| = beta is the
  kink of the piecewise definition, and finite differences straddling it are
  only first-order accurate. beta = 0 gives plain L1, whose kink is at x = 0
  (subgradient sign(0) = 0). loss = mean over the M entries.

Shapes: pred and target of the same shape. Every loss returns
``(loss scalar, cache)``; the backward returns ``RegressionGrads(dpred, dtarget)``
with dtarget = -dpred (all three depend on pred - target only), so the same
function serves when both sides are predictions. When the target is a label,
ignore dtarget.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from .cross_entropy import check_scalar_cotangent

__all__ = ["mse_forward", "mse_backward", "l2_distance_forward", "l2_distance_backward",
           "smooth_l1_forward", "smooth_l1_backward", "RegressionCache", "RegressionGrads"]


class RegressionCache(NamedTuple):
    dloss_ddiff: np.ndarray    # d(loss)/d(pred - target), the whole backward up to the cotangent


class RegressionGrads(NamedTuple):
    dpred: np.ndarray
    dtarget: np.ndarray


def _diff(pred, target, min_ndim=0):
    spec = tuple(f"d{i}" for i in range(pred.ndim)) if isinstance(pred, np.ndarray) else ()
    if isinstance(pred, np.ndarray) and pred.ndim < min_ndim:
        raise ValueError(f"pred: expected at least {min_ndim} dims (..., D), got shape {pred.shape}")
    dims = check_array("pred", pred, spec)
    check_array("target", target, spec, dims)
    return pred - target


def _backward(dloss, cache: RegressionCache) -> RegressionGrads:
    g = check_scalar_cotangent("dloss", dloss)
    dpred = g * cache.dloss_ddiff
    return RegressionGrads(dpred, -dpred)


def mse_forward(pred: np.ndarray, target: np.ndarray):
    """Mean squared error over all entries. pred, target: any equal shape."""
    x = _diff(pred, target)
    m = max(x.size, 1)
    loss = np.sum(x * x) / m
    return pred.dtype.type(loss), RegressionCache(2.0 * x / m)


def mse_backward(dloss, cache: RegressionCache) -> RegressionGrads:
    """dpred = dloss * 2 (pred - target) / M."""
    return _backward(dloss, cache)


def l2_distance_forward(pred: np.ndarray, target: np.ndarray):
    """Mean Euclidean distance over the last axis. pred, target (..., D)."""
    x = _diff(pred, target, min_ndim=1)
    dist = np.sqrt(np.sum(x * x, axis=-1))                 # (...,)
    p = max(dist.size, 1)
    loss = np.sum(dist) / p
    safe = np.where(dist > 0, dist, 1.0)
    ddiff = np.where(dist[..., None] > 0, x / safe[..., None], 0.0) / p   # subgradient 0 at dist = 0
    return pred.dtype.type(loss), RegressionCache(ddiff.astype(pred.dtype))


def l2_distance_backward(dloss, cache: RegressionCache) -> RegressionGrads:
    """dpred_k = dloss * (pred_k - target_k) / (||pred_k - target_k|| P); 0 where the distance is 0."""
    return _backward(dloss, cache)


def smooth_l1_forward(pred: np.ndarray, target: np.ndarray, beta: float = 1.0):
    """Mean smooth-L1 (Huber / beta) loss over all entries. pred, target: equal shape."""
    if not (beta >= 0 and np.isfinite(beta)):
        raise ValueError(f"beta: must be a finite number >= 0, got {beta}")
    x = _diff(pred, target)
    m = max(x.size, 1)
    ax = np.abs(x)
    inside = ax < beta
    safe_beta = beta if beta > 0 else 1.0                  # beta = 0: 'inside' is empty anyway
    per_entry = np.where(inside, 0.5 * x * x / safe_beta, ax - 0.5 * beta)
    ddiff = np.where(inside, x / safe_beta, np.sign(x)) / m
    return pred.dtype.type(np.sum(per_entry) / m), RegressionCache(ddiff.astype(pred.dtype))


def smooth_l1_backward(dloss, cache: RegressionCache) -> RegressionGrads:
    """dpred = dloss * (x / beta if |x| < beta else sign(x)) / M, x = pred - target."""
    return _backward(dloss, cache)
