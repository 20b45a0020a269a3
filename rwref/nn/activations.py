"""Element-wise activations: ReLU, SiLU (swish), GELU (exact) and sigmoid.

Each is a forward/backward pair on an array of any shape; ``y`` has the shape
of ``x`` and the backward is the element-wise product ``dx = dy * f'(x)``.

    op        forward f(x)                       derivative f'(x)
    relu      max(x, 0)                          1 if x > 0 else 0
    sigmoid   s(x) = 1 / (1 + exp(-x))           s (1 - s)
    silu      x s(x)            (= swish)        s (1 + x (1 - s))
    gelu      x Phi(x),  Phi(x) = (1 + erf(x / sqrt 2)) / 2
                                                 Phi(x) + x phi(x),  phi = exp(-x^2/2) / sqrt(2 pi)

GELU here is the *exact*, erf-based definition (torch's ``approximate="none"``),
not the tanh approximation; the two differ by up to ~5e-4 near |x| ~ 2.

Non-differentiable point: ReLU has a kink at x = 0. We use the subgradient 0
there (as PyTorch does); gradchecks keep inputs away from 0. The other three
are smooth everywhere.

The OccWorld-style VQ-VAE (DESIGN.md §5) uses swish (= SiLU); the world-model
FFN (Eq. 18 blocks) uses GELU.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.special import erf

from ..core.checks import check_array

__all__ = ["relu_forward", "relu_backward", "ReluCache", "ReluGrads",
           "sigmoid_forward", "sigmoid_backward", "SigmoidCache", "SigmoidGrads",
           "silu_forward", "silu_backward", "SiluCache", "SiluGrads",
           "swish_forward", "swish_backward",
           "gelu_forward", "gelu_backward", "GeluCache", "GeluGrads",
           "stable_sigmoid"]


def _check_x(x):
    check_array("x", x, (None,) * np.ndim(x))


def _check_dy(dy, x):
    check_array("dy", dy, x.shape, finite=False)


def stable_sigmoid(x: np.ndarray) -> np.ndarray:
    """1 / (1 + exp(-x)) without overflow: for x < 0 use exp(x) / (1 + exp(x)).

    Either branch only ever exponentiates a non-positive number, so no inf
    appears for x = +-1000 (the naive form overflows exp(1000) for x = -1000).
    """
    z = np.exp(-np.abs(x))             # in (0, 1]
    return np.where(x >= 0, 1.0 / (1.0 + z), z / (1.0 + z)).astype(x.dtype, copy=False)


# ----------------------------------------------------------------------------- ReLU

class ReluCache(NamedTuple):
    positive: np.ndarray   # bool, x > 0 (the kink x = 0 counts as "not positive")


class ReluGrads(NamedTuple):
    dx: np.ndarray


def relu_forward(x: np.ndarray):
    """y = max(x, 0). x (...) -> y (...). Kink at x = 0 (subgradient 0 used)."""
    _check_x(x)
    positive = x > 0
    return np.where(positive, x, 0).astype(x.dtype, copy=False), ReluCache(positive)


def relu_backward(dy: np.ndarray, cache: ReluCache) -> ReluGrads:
    """dx = dy * [x > 0]."""
    check_array("dy", dy, cache.positive.shape, finite=False)
    return ReluGrads(np.where(cache.positive, dy, 0).astype(dy.dtype, copy=False))


# -------------------------------------------------------------------------- sigmoid

class SigmoidCache(NamedTuple):
    s: np.ndarray          # sigmoid(x), which is all the backward needs


class SigmoidGrads(NamedTuple):
    dx: np.ndarray


def sigmoid_forward(x: np.ndarray):
    """y = 1 / (1 + exp(-x)), computed without overflow. x (...) -> y (...)."""
    _check_x(x)
    s = stable_sigmoid(x)
    return s, SigmoidCache(s)


def sigmoid_backward(dy: np.ndarray, cache: SigmoidCache) -> SigmoidGrads:
    """dx = dy * s (1 - s)."""
    s = cache.s
    _check_dy(dy, s)
    return SigmoidGrads(dy * s * (1 - s))


# ---------------------------------------------------------------------- SiLU / swish

class SiluCache(NamedTuple):
    x: np.ndarray
    s: np.ndarray          # sigmoid(x)


class SiluGrads(NamedTuple):
    dx: np.ndarray


def silu_forward(x: np.ndarray):
    """y = x * sigmoid(x) (also called swish). x (...) -> y (...)."""
    _check_x(x)
    s = stable_sigmoid(x)
    return x * s, SiluCache(x, s)


def silu_backward(dy: np.ndarray, cache: SiluCache) -> SiluGrads:
    """d/dx [x s(x)] = s + x s (1 - s) = s (1 + x (1 - s)); dx = dy * that."""
    x, s = cache
    _check_dy(dy, x)
    return SiluGrads(dy * s * (1 + x * (1 - s)))


# Swish with beta = 1 is SiLU; the OccWorld VAE calls it swish.
swish_forward = silu_forward
swish_backward = silu_backward


# ----------------------------------------------------------------------------- GELU

class GeluCache(NamedTuple):
    x: np.ndarray
    cdf: np.ndarray        # Phi(x), the standard normal CDF


class GeluGrads(NamedTuple):
    dx: np.ndarray


# Python floats, not np.float64: NumPy 2 treats Python scalars as "weak", so
# float32 inputs stay float32.
_INV_SQRT2 = 1.0 / math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


def gelu_forward(x: np.ndarray):
    """Exact GELU: y = x Phi(x), Phi(x) = (1 + erf(x / sqrt 2)) / 2. x (...) -> y (...).

    This is the erf form, not the tanh approximation.
    """
    _check_x(x)
    cdf = (0.5 * (1.0 + erf(x * _INV_SQRT2))).astype(x.dtype, copy=False)
    return x * cdf, GeluCache(x, cdf)


def gelu_backward(dy: np.ndarray, cache: GeluCache) -> GeluGrads:
    """d/dx [x Phi(x)] = Phi(x) + x phi(x), phi(x) = exp(-x^2 / 2) / sqrt(2 pi)."""
    x, cdf = cache
    _check_dy(dy, x)
    pdf = (_INV_SQRT_2PI * np.exp(-0.5 * x * x)).astype(x.dtype, copy=False)
    return GeluGrads(dy * (cdf + x * pdf))
