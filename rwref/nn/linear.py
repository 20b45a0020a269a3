"""Linear (fully connected) layer: y = x W^T + b over the last axis.

Forward:   y[..., o] = sum_i x[..., i] W[o, i] + b[o]
Backward:  dx = dy W,   dW = sum_batch dy^T x,   db = sum_batch dy

Shapes: x (..., C_in), W (C_out, C_in), b (C_out,) -> y (..., C_out).
This file is the style template for every op in ``rwref.nn``: the forward and
backward sit side by side, the cache is an explicit NamedTuple, shapes are
checked on entry, grads come back as a NamedTuple of ``d<name>`` fields.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from .module import Module, init_uniform_fan_in

__all__ = ["linear_forward", "linear_backward", "LinearCache", "LinearGrads", "Linear"]


class LinearCache(NamedTuple):
    x: np.ndarray
    W: np.ndarray
    has_bias: bool


class LinearGrads(NamedTuple):
    dx: np.ndarray
    dW: np.ndarray
    db: np.ndarray | None


def linear_forward(x: np.ndarray, W: np.ndarray, b: np.ndarray | None = None):
    """y = x W^T + b. x (..., C_in), W (C_out, C_in), b (C_out,) or None."""
    dims = check_array("W", W, ("C_out", "C_in"))
    check_array("x", x, (None,) * (x.ndim - 1) + ("C_in",), dims)
    if b is not None:
        check_array("b", b, ("C_out",), dims)
    # One 2-D GEMM over all leading axes: NumPy's matmul on a stacked (..., T, C) input
    # calls BLAS once per leading index, which is 3-5x slower for short T.
    y = x.reshape(-1, x.shape[-1]) @ W.T
    if b is not None:
        y += b
    return y.reshape(x.shape[:-1] + (W.shape[0],)), LinearCache(x, W, b is not None)


def linear_backward(dy: np.ndarray, cache: LinearCache) -> LinearGrads:
    x, W, has_bias = cache
    check_array("dy", dy, x.shape[:-1] + (W.shape[0],), finite=False)
    x2 = x.reshape(-1, x.shape[-1])
    dy2 = dy.reshape(-1, dy.shape[-1])
    dx = (dy2 @ W).reshape(x.shape)
    dW = dy2.T @ x2
    db = dy2.sum(axis=0) if has_bias else None
    return LinearGrads(dx, dW, db)


class Linear(Module):
    """params: W (C_out, C_in), b (C_out,)."""

    def __init__(self, rng: np.random.Generator, c_in: int, c_out: int, bias: bool = True,
                 dtype=np.float32):
        super().__init__()
        self.params["W"] = init_uniform_fan_in(rng, (c_out, c_in), c_in, dtype)
        if bias:
            self.params["b"] = np.zeros(c_out, dtype)

    def forward(self, x):
        return linear_forward(x, self.params["W"], self.params.get("b"))

    def backward(self, dy, cache):
        g = linear_backward(dy, cache)
        grads = {"W": g.dW}
        if "b" in self.params:
            grads["b"] = g.db
        return {"dx": g.dx}, grads
