"""Layer normalisation over a tuple of trailing axes, with an element-wise affine.

x has shape (*lead, *norm) where ``norm`` are the k trailing axes named by
``axes`` (e.g. (-1,) for a transformer's channel axis C, or (-3, -2, -1)).
For every leading index the statistics run over the M = prod(norm) entries:

    mu    = mean(x over norm axes)
    var   = mean((x - mu)^2)                (biased, as in PyTorch)
    r     = 1 / sqrt(var + eps)
    xhat  = (x - mu) r
    y     = gamma xhat + beta               gamma, beta of shape ``norm``

Backward (docs/derivations/normalisation.md; same algebra as group norm, with
the "group" being the normalised slice), g = dy gamma:

    dbeta  = sum_{lead} dy,   dgamma = sum_{lead} dy xhat
    dx     = r (g - mean(g) - xhat mean(g xhat))        means over norm axes

Shapes: x (..., *norm), gamma (*norm), beta (*norm) -> y like x.
Smooth everywhere (eps > 0). Used before attention and FFN in the world-model
blocks (Eq. 18).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from .module import Module

__all__ = ["layer_norm_forward", "layer_norm_backward", "LayerNormCache", "LayerNormGrads",
           "LayerNorm", "trailing_axes"]


class LayerNormCache(NamedTuple):
    xhat: np.ndarray       # (..., *norm) normalised input
    rstd: np.ndarray       # (..., 1, ..., 1) 1 / sqrt(var + eps), keepdims over norm axes
    gamma: np.ndarray      # (*norm)
    axes: tuple            # the normalised axes, positive and sorted


class LayerNormGrads(NamedTuple):
    dx: np.ndarray
    dgamma: np.ndarray
    dbeta: np.ndarray


def trailing_axes(axes, ndim: int) -> tuple:
    """Validate that ``axes`` are exactly the last k axes of an ndim array.

    Returns them as sorted positive ints, e.g. (-2, -1) with ndim 4 -> (2, 3).
    Non-trailing axes are refused: the affine params then would not have the
    normalised shape as a contiguous suffix.
    """
    if isinstance(axes, (int, np.integer)):
        axes = (axes,)
    axes = tuple(axes)
    if not axes:
        raise ValueError("layer_norm: axes must name at least one axis")
    pos = []
    for a in axes:
        if not isinstance(a, (int, np.integer)) or isinstance(a, bool) or not -ndim <= a < ndim:
            raise ValueError(f"layer_norm: axis {a!r} is invalid for an array with {ndim} dims")
        pos.append(int(a) % ndim)
    pos = tuple(sorted(pos))
    if len(set(pos)) != len(pos) or pos != tuple(range(ndim - len(pos), ndim)):
        raise ValueError(f"layer_norm: axes {axes} must be distinct trailing axes of an array "
                         f"with {ndim} dims (e.g. (-1,) or (-2, -1))")
    return pos


def layer_norm_forward(x: np.ndarray, gamma: np.ndarray, beta: np.ndarray, axes=(-1,),
                       eps: float = 1e-5):
    """LayerNorm over trailing ``axes``. x (..., *norm), gamma, beta (*norm) -> y like x."""
    if not isinstance(x, np.ndarray):
        raise TypeError(f"x: expected a numpy array, got {type(x).__name__}")
    axes = trailing_axes(axes, x.ndim)
    norm_shape = x.shape[axes[0]:]
    check_array("x", x, (None,) * x.ndim)
    check_array("gamma", gamma, norm_shape)
    check_array("beta", beta, norm_shape)
    if not eps > 0:
        raise ValueError(f"layer_norm: eps must be > 0, got {eps}")
    if int(np.prod(norm_shape)) == 0:
        raise ValueError(f"x: layer_norm over axes {axes} of shape {x.shape} is empty")
    mean = x.mean(axis=axes, keepdims=True)
    centred = x - mean
    var = np.mean(centred * centred, axis=axes, keepdims=True)
    rstd = 1.0 / np.sqrt(var + eps)
    xhat = centred * rstd
    return xhat * gamma + beta, LayerNormCache(xhat, rstd, gamma, axes)


def layer_norm_backward(dy: np.ndarray, cache: LayerNormCache) -> LayerNormGrads:
    """dx = r (g - mean(g) - xhat mean(g xhat)), g = dy gamma; dgamma, dbeta sums over lead."""
    xhat, rstd, gamma, axes = cache
    check_array("dy", dy, xhat.shape, finite=False)
    lead = tuple(range(axes[0]))
    dbeta = dy.sum(axis=lead)
    dgamma = (dy * xhat).sum(axis=lead)
    g = dy * gamma
    mean_g = g.mean(axis=axes, keepdims=True)
    mean_gx = (g * xhat).mean(axis=axes, keepdims=True)
    dx = rstd * (g - mean_g - xhat * mean_gx)
    return LayerNormGrads(dx, dgamma, dbeta)


class LayerNorm(Module):
    """params: gamma (*norm) = 1, beta (*norm) = 0. Normalises the trailing
    ``len(normalized_shape)`` axes. No random initialisation, so no ``rng``."""

    def __init__(self, normalized_shape, eps: float = 1e-5, dtype=np.float32, ops=None):
        """``ops``: an ``rwref.nn.backend.Ops`` whose layer-norm pair to call (None: the
        functions of this file, the same as ``backend.NUMPY``)."""
        super().__init__()
        self.ops = ops
        if isinstance(normalized_shape, (int, np.integer)):
            normalized_shape = (int(normalized_shape),)
        self.normalized_shape = tuple(int(s) for s in normalized_shape)
        if not self.normalized_shape or min(self.normalized_shape) < 1:
            raise ValueError(f"LayerNorm: normalized_shape must be positive sizes, got "
                             f"{normalized_shape!r}")
        self.axes = tuple(range(-len(self.normalized_shape), 0))
        self.eps = eps
        self.params["gamma"] = np.ones(self.normalized_shape, dtype)
        self.params["beta"] = np.zeros(self.normalized_shape, dtype)

    def forward(self, x):
        forward = layer_norm_forward if self.ops is None else self.ops.layer_norm_forward
        return forward(x, self.params["gamma"], self.params["beta"], self.axes, self.eps)

    def backward(self, dy, cache):
        g = (layer_norm_backward if self.ops is None else self.ops.layer_norm_backward)(dy, cache)
        return {"dx": g.dx}, {"gamma": g.dgamma, "beta": g.dbeta}
