"""Softmax and log-softmax over one chosen axis (numerically stable).

Along the chosen axis (index j), for every other index fixed:

    softmax:      p_j = exp(x_j - m) / sum_k exp(x_k - m),      m = max_k x_k
    log-softmax:  l_j = x_j - m - log sum_k exp(x_k - m)

Subtracting the max m changes nothing mathematically (softmax is invariant to
adding a constant along the axis) but keeps every exponent <= 0, so exp never
overflows and at least one term of the sum is exactly 1 (no log 0).

Backward (derivation in docs/derivations/attention.md §1):

    softmax:      dx_j = p_j (dy_j - sum_k dy_k p_k)
    log-softmax:  dx_j = dy_j - p_j sum_k dy_k

Shapes: x (...) any shape, ``axis`` any valid axis; y has the shape of x.
Both are smooth everywhere. Softmax turns logits into the class distribution
of the cross-entropy in Eq. 14/19/20 and is the attention weighting of Eq. 18.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array

__all__ = ["softmax_forward", "softmax_backward", "SoftmaxCache", "SoftmaxGrads",
           "log_softmax_forward", "log_softmax_backward", "LogSoftmaxCache", "LogSoftmaxGrads",
           "stable_softmax", "normalise_axis"]


def normalise_axis(axis: int, ndim: int, name: str = "axis") -> int:
    """Turn a possibly negative ``axis`` into 0..ndim-1, or raise ``ValueError``."""
    if not isinstance(axis, (int, np.integer)) or isinstance(axis, bool):
        raise TypeError(f"{name}: expected an int, got {type(axis).__name__}")
    if not -ndim <= axis < ndim:
        raise ValueError(f"{name}={axis} is out of range for an array with {ndim} dims")
    return int(axis) % ndim


def stable_softmax(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Max-shifted softmax. Entries equal to -inf get probability exactly 0.

    This is the plain numerical kernel (no checks) shared with attention, where
    masked scores are -inf. Every slice along ``axis`` needs one finite entry.
    """
    e = x - np.max(x, axis=axis, keepdims=True)
    np.exp(e, out=e)                   # in place; exp(-inf - m) = 0: masked entries vanish
    e /= np.sum(e, axis=axis, keepdims=True)
    return e


# -------------------------------------------------------------------------- softmax

class SoftmaxCache(NamedTuple):
    p: np.ndarray          # the output probabilities; the backward needs only these
    axis: int


class SoftmaxGrads(NamedTuple):
    dx: np.ndarray


def softmax_forward(x: np.ndarray, axis: int = -1):
    """p = softmax(x) along ``axis``. x (...) -> p (...), each slice sums to 1."""
    check_array("x", x, (None,) * np.ndim(x))
    axis = normalise_axis(axis, x.ndim)
    if x.shape[axis] == 0:
        raise ValueError(f"x: softmax axis {axis} has size 0 (shape {x.shape})")
    p = stable_softmax(x, axis)
    return p, SoftmaxCache(p, axis)


def softmax_backward(dy: np.ndarray, cache: SoftmaxCache) -> SoftmaxGrads:
    """dx = p * (dy - sum(dy * p, axis)). dx = J^T dy, J = diag(p) - p p^T (symmetric)."""
    p, axis = cache
    check_array("dy", dy, p.shape, finite=False)
    inner = np.sum(dy * p, axis=axis, keepdims=True)
    return SoftmaxGrads(p * (dy - inner))


# ---------------------------------------------------------------------- log-softmax

class LogSoftmaxCache(NamedTuple):
    p: np.ndarray          # softmax(x) = exp(log-softmax)
    axis: int


class LogSoftmaxGrads(NamedTuple):
    dx: np.ndarray


def log_softmax_forward(x: np.ndarray, axis: int = -1):
    """l = x - logsumexp(x) along ``axis``, computed as x - m - log sum exp(x - m).

    x (...) -> l (...). Unlike log(softmax(x)), this never produces -inf for a
    finite x (e.g. x = [0, -1000] gives [0, -1000], not [0, -inf]).
    """
    check_array("x", x, (None,) * np.ndim(x))
    axis = normalise_axis(axis, x.ndim)
    if x.shape[axis] == 0:
        raise ValueError(f"x: log-softmax axis {axis} has size 0 (shape {x.shape})")
    shifted = x - np.max(x, axis=axis, keepdims=True)
    log_sum = np.log(np.sum(np.exp(shifted), axis=axis, keepdims=True))
    y = shifted - log_sum
    return y, LogSoftmaxCache(np.exp(y), axis)


def log_softmax_backward(dy: np.ndarray, cache: LogSoftmaxCache) -> LogSoftmaxGrads:
    """dx = dy - p * sum(dy, axis), i.e. dx = J^T dy with J = dl/dx = I - 1 p^T."""
    p, axis = cache
    check_array("dy", dy, p.shape, finite=False)
    return LogSoftmaxGrads(dy - p * np.sum(dy, axis=axis, keepdims=True))
