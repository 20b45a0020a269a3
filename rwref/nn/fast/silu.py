"""Numba twin of SiLU / swish (``rwref.nn.activations.silu_forward/backward``).

Same maths and cache as the reference, one pass over memory per direction:

    z = exp(-|x|),   s = 1 / (1 + z) for x >= 0,  z / (1 + z) for x < 0      (no overflow)
    y = x s,         dx = dy s (1 + x (1 - s))

float32 takes exp from ``simd_rows.exp32_inplace`` (a vectorising polynomial, within
1 ulp of np.exp); float64 calls libm. The values agree with the NumPy twin to a few
ulp (``tests/nn/fast/test_silu.py``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..activations import SiluCache, SiluGrads, _check_dy, _check_x
from .simd_rows import exp32_inplace

__all__ = ["silu_forward", "silu_backward", "swish_forward", "swish_backward"]

_CHUNK = 2048          # elements per parallel task; its scratch stays in L1


# error_model="numpy": no ZeroDivisionError test on 1 / (1 + z), whose branch would
# keep the loop scalar (the divisor is >= 1). Slices: indices known >= 0, so the loops
# vectorise (see rwref.nn.fast.gelu).
@numba.njit(cache=True, error_model="numpy")
def _forward32_chunk(x, y, s, scratch):
    one = np.float32(1.0)
    n = x.size
    for j in range(n):
        s[j] = -abs(x[j])
    exp32_inplace(s, 0, n, scratch)
    for j in range(n):
        z = s[j]
        inv = one / (one + z)
        sj = inv if x[j] >= 0 else z * inv
        s[j] = sj
        y[j] = x[j] * sj


@numba.njit(parallel=True, cache=True)
def _forward32(x, y, s):
    n = x.size
    for c in numba.prange((n + _CHUNK - 1) // _CHUNK):
        a, b = c * _CHUNK, min(n, (c + 1) * _CHUNK)
        scratch = np.empty(b - a, np.int32)
        _forward32_chunk(x[a:b], y[a:b], s[a:b], scratch)


@numba.njit(parallel=True, cache=True)
def _forward64(x, y, s):
    for i in numba.prange(x.size):
        z = math.exp(-abs(x[i]))
        sj = 1.0 / (1.0 + z) if x[i] >= 0 else z / (1.0 + z)
        s[i] = sj
        y[i] = x[i] * sj


@numba.njit(parallel=True, cache=True, fastmath=True)
def _backward(dy, x, s, dx):
    one = x.dtype.type(1.0)
    for i in numba.prange(x.size):
        si = s[i]
        dx[i] = dy[i] * si * (one + x[i] * (one - si))


def silu_forward(x: np.ndarray):
    """y = x sigmoid(x). x (...) float32/float64 -> (y, SiluCache)."""
    _check_x(x)
    if x.dtype not in (np.float32, np.float64):
        raise TypeError(f"silu_forward (numba): x must be float32 or float64, got {x.dtype}")
    xc = np.ascontiguousarray(x)
    y, s = np.empty_like(xc), np.empty_like(xc)
    (_forward32 if xc.dtype == np.float32 else _forward64)(xc.reshape(-1), y.reshape(-1),
                                                           s.reshape(-1))
    return y, SiluCache(xc, s)


def silu_backward(dy: np.ndarray, cache: SiluCache) -> SiluGrads:
    """dx = dy s (1 + x (1 - s))."""
    x, s = cache
    _check_dy(dy, x)
    dyc = np.ascontiguousarray(dy, dtype=x.dtype)
    dx = np.empty_like(x)
    _backward(dyc.reshape(-1), x.reshape(-1), s.reshape(-1), dx.reshape(-1))
    return SiluGrads(dx)


# Swish with beta = 1 is SiLU (the OccWorld VAE's name for it).
swish_forward = silu_forward
swish_backward = silu_backward
