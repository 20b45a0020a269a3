"""Numba twin of the exact GELU (``rwref.nn.activations.gelu_forward/backward``).

Same maths, one pass over memory instead of five NumPy passes:

    forward:   Phi = (1 + erf(x / sqrt 2)) / 2,     y = x Phi           (cache Phi)
    backward:  dx = dy (Phi + x phi(x)),  phi(x) = exp(-x^2 / 2) / sqrt(2 pi)

float64 (gradchecks) calls libm's erf per value. float32 (training) cannot afford
that: glibc's ``erff`` is a scalar call of ~18 ns here, which made this kernel no
faster than NumPy. So float32 writes Phi through the complementary error function,
which needs only a polynomial and an exp, and both vectorise:

    z = |x| / sqrt 2,   t = 1 / (1 + z / 2)
    erfc(z) = t exp(-z^2 + P(t)),        P of degree 9 in t
    Phi = erfc(z) / 2 for x < 0,   1 - erfc(z) / 2 for x >= 0

The form of the fit is the classical one (Numerical Recipes' ``erfcc``); the
coefficients below are our own least-squares fit of log(erfc(z) / t) + z^2 over
z in [0, 9.5] in float64. Evaluated in float32, |Phi - Phi_exact| <= 3e-7 for every
x (``tests/nn/fast/test_gelu.py``), i.e. a few float32 ulp; NumPy's own float32
path has ~6e-8 absolute error but loses all relative precision for x < -5, where
1 + erf cancels. The exp is ``simd_rows.exp32_inplace`` (a vectorising polynomial).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..activations import GeluCache, GeluGrads, _check_dy, _check_x
from .simd_rows import exp32_inplace

__all__ = ["gelu_forward", "gelu_backward"]

_INV_SQRT2 = 1.0 / math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
_CHUNK = 2048          # elements per parallel task; its scratch rows stay in L1

# P(t) = sum_k _ERFC_POLY[k] t^k (see the module docstring for the fit)
_ERFC_POLY = np.array([-1.265471222e+00, 9.991867104e-01, 3.811273371e-01, 6.474556665e-02,
                       -9.889740274e-02, 1.304350538e-01, -9.781430259e-01, 1.388990132e+00,
                       -7.882061866e-01, 1.662332708e-01], np.float32)


# error_model="numpy": no ZeroDivisionError test on 1 / (1 + z / 2), whose branch would
# keep the loop scalar (the divisor is >= 1 anyway). Each chunk function works on
# slices: their indices are known to be >= 0, so Numba drops the wraparound test that
# would also block vectorisation.
@numba.njit(cache=True, error_model="numpy")
def _forward32_chunk(x, y, cdf, t, scratch, poly):
    """cdf = Phi(x), y = x Phi(x) on equal-length float32 slices (the erfc form)."""
    half, one = np.float32(0.5), np.float32(1.0)
    inv_sqrt2 = np.float32(_INV_SQRT2)
    n = x.size
    for j in range(n):
        z = abs(x[j]) * inv_sqrt2
        tj = one / (one + half * z)
        # Horner, written out: a loop over k would keep LLVM from vectorising over j
        p = ((((((((poly[9] * tj + poly[8]) * tj + poly[7]) * tj + poly[6]) * tj + poly[5])
                 * tj + poly[4]) * tj + poly[3]) * tj + poly[2]) * tj + poly[1]) * tj + poly[0]
        t[j] = tj
        cdf[j] = p - z * z                   # exp's argument, then Phi, in place
    exp32_inplace(cdf, 0, n, scratch)
    for j in range(n):
        e = half * t[j] * cdf[j]
        phi = e if x[j] < 0 else one - e
        cdf[j] = phi
        y[j] = x[j] * phi


@numba.njit(parallel=True, cache=True)
def _forward32(x, y, cdf, poly):
    n = x.size
    for c in numba.prange((n + _CHUNK - 1) // _CHUNK):
        a, b = c * _CHUNK, min(n, (c + 1) * _CHUNK)
        t = np.empty(b - a, np.float32)
        scratch = np.empty(b - a, np.int32)
        _forward32_chunk(x[a:b], y[a:b], cdf[a:b], t, scratch, poly)


@numba.njit(parallel=True, cache=True)
def _forward64(x, y, cdf):
    for i in numba.prange(x.size):
        p = 0.5 * (1.0 + math.erf(x[i] * _INV_SQRT2))
        cdf[i] = p
        y[i] = x[i] * p


@numba.njit(cache=True)
def _backward32_chunk(dy, x, cdf, dx, scratch):
    """dx = dy (Phi + x phi(x)) on equal-length float32 slices (dx holds phi's exp first)."""
    minus_half = np.float32(-0.5)
    inv_sqrt_2pi = np.float32(_INV_SQRT_2PI)
    n = x.size
    for j in range(n):
        dx[j] = minus_half * x[j] * x[j]
    exp32_inplace(dx, 0, n, scratch)
    for j in range(n):
        dx[j] = dy[j] * (cdf[j] + x[j] * inv_sqrt_2pi * dx[j])


@numba.njit(parallel=True, cache=True)
def _backward32(dy, x, cdf, dx):
    n = x.size
    for c in numba.prange((n + _CHUNK - 1) // _CHUNK):
        a, b = c * _CHUNK, min(n, (c + 1) * _CHUNK)
        scratch = np.empty(b - a, np.int32)
        _backward32_chunk(dy[a:b], x[a:b], cdf[a:b], dx[a:b], scratch)


@numba.njit(parallel=True, cache=True)
def _backward64(dy, x, cdf, dx):
    for i in numba.prange(x.size):
        v = x[i]
        dx[i] = dy[i] * (cdf[i] + v * _INV_SQRT_2PI * math.exp(-0.5 * v * v))


def gelu_forward(x: np.ndarray):
    """Exact GELU y = x Phi(x) (the erf form). x (...) float32/float64 -> (y, GeluCache)."""
    _check_x(x)
    if x.dtype not in (np.float32, np.float64):
        raise TypeError(f"gelu_forward (numba): x must be float32 or float64, got {x.dtype}")
    xc = np.ascontiguousarray(x)
    y, cdf = np.empty_like(xc), np.empty_like(xc)
    if xc.dtype == np.float32:
        _forward32(xc.reshape(-1), y.reshape(-1), cdf.reshape(-1), _ERFC_POLY)
    else:
        _forward64(xc.reshape(-1), y.reshape(-1), cdf.reshape(-1))
    return y, GeluCache(xc, cdf)


def gelu_backward(dy: np.ndarray, cache: GeluCache) -> GeluGrads:
    """dx = dy (Phi(x) + x phi(x)). dy like x."""
    x, cdf = cache
    _check_dy(dy, x)
    dyc = np.ascontiguousarray(dy, dtype=x.dtype)
    dx = np.empty_like(x)
    kernel = _backward32 if x.dtype == np.float32 else _backward64
    kernel(dyc.reshape(-1), x.reshape(-1), cdf.reshape(-1), dx.reshape(-1))
    return GeluGrads(dx)
