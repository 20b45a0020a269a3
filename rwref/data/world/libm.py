"""Transcendental functions that give the same bits on every x86-64 CPU we run on.

Why this file exists
--------------------
NumPy picks its float64 ``sin``, ``cos``, ``tan``, ``arctan``, ``arctan2``,
``arcsin``, ``exp`` ... loops at run time by CPU: on an AVX-512 machine it uses
vectorised (SVML-style) implementations, on an AVX2-only machine it calls the C
library (glibc's ``libm``). Both are accurate to a few ulp, but they do not
agree in the last bit. The synthetic world (``rwref.data.world``) feeds such
values into camera rotations, agent headings, ego paths and ray casting, so a
data set generated on one CPU differed in its last bits, and hence in its file
bytes, from one generated on the other (issue 18).

Here every function is an elementwise loop compiled by Numba that calls the C
library's scalar function (Numba lowers ``math.sin`` to a call of ``sin`` in the
process's libm). glibc selects one implementation for every CPU that has FMA and
AVX2 (all the machines this project runs on, AVX-512 or not), so the results are
the same bits on all of them. With ``NUMBA_DISABLE_JIT=1`` the loop runs in
Python and ``math.sin`` calls the same libm function, so the bits do not change.
What this cannot cover: BLAS. A matrix product picks its OpenBLAS kernel by CPU
too, so the generator's few matrix products (rigid transforms of points) may
still differ in the last bit; the portable data check
(``rwref.data.portable``) is what tolerates such residues.

The NumPy twin of each function is the NumPy ufunc of the same name
(``np.sin``, ...): on an AVX2 machine the two agree bitwise, on an AVX-512
machine to a few ulp (``tests/data/world/test_libm.py``). ``hypot`` is here so
that the generator takes all its geometry from one place (Numba's
``math.hypot`` and ``np.hypot`` agreed bitwise on an AVX2 machine; CPython's
``math.hypot`` is a different, own implementation).

Shapes: every function takes array-likes (broadcast for the two-argument ones)
and returns float64 of the broadcast shape; a 0-d input gives a NumPy float64
scalar, as the ufuncs do.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["sin", "cos", "tan", "arctan", "arcsin", "exp", "arctan2", "hypot", "wrap_angle"]


# One small kernel per function: explicit loops, so that each calls exactly one
# scalar C function per element (no vector library is linked into Numba here).
@njit(cache=True)
def _sin_kernel(x, out):
    for i in range(x.size):
        out[i] = math.sin(x[i])


@njit(cache=True)
def _cos_kernel(x, out):
    for i in range(x.size):
        out[i] = math.cos(x[i])


@njit(cache=True)
def _tan_kernel(x, out):
    for i in range(x.size):
        out[i] = math.tan(x[i])


@njit(cache=True)
def _arctan_kernel(x, out):
    for i in range(x.size):
        out[i] = math.atan(x[i])


# The two guards give the compiled and the NUMBA_DISABLE_JIT paths the same answer
# (NaN, inf) where Python's math would raise instead.
@njit(cache=True)
def _arcsin_kernel(x, out):
    for i in range(x.size):
        out[i] = math.asin(x[i]) if abs(x[i]) <= 1.0 else math.nan


_EXP_MAX = 709.782712893384   # log of the largest float64


@njit(cache=True)
def _exp_kernel(x, out):
    for i in range(x.size):
        out[i] = math.inf if x[i] > _EXP_MAX else math.exp(x[i])


@njit(cache=True)
def _arctan2_kernel(y, x, out):
    for i in range(y.size):
        out[i] = math.atan2(y[i], x[i])


@njit(cache=True)
def _hypot_kernel(a, b, out):
    for i in range(a.size):
        out[i] = math.hypot(a[i], b[i])


def _flat(x) -> tuple[np.ndarray, tuple]:
    arr = np.asarray(x, dtype=np.float64)
    return np.ascontiguousarray(arr).reshape(-1), arr.shape


def _shaped(out: np.ndarray, shape: tuple):
    out = out.reshape(shape)
    return out[()] if out.ndim == 0 else out


def _unary(kernel, x):
    flat, shape = _flat(x)
    out = np.empty_like(flat)
    if flat.size:
        kernel(flat, out)
    return _shaped(out, shape)


def _binary(kernel, a, b):
    a, b = np.broadcast_arrays(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    fa, shape = _flat(a)
    fb, _ = _flat(b)
    out = np.empty_like(fa)
    if fa.size:
        kernel(fa, fb, out)
    return _shaped(out, shape)


def sin(x):
    """sin(x), elementwise (twin: ``np.sin``)."""
    return _unary(_sin_kernel, x)


def cos(x):
    """cos(x), elementwise (twin: ``np.cos``)."""
    return _unary(_cos_kernel, x)


def tan(x):
    """tan(x), elementwise (twin: ``np.tan``)."""
    return _unary(_tan_kernel, x)


def arctan(x):
    """arctan(x) in (-pi/2, pi/2), elementwise (twin: ``np.arctan``)."""
    return _unary(_arctan_kernel, x)


def arcsin(x):
    """arcsin(x) in [-pi/2, pi/2] for x in [-1, 1] (NaN outside), elementwise (twin: ``np.arcsin``)."""
    return _unary(_arcsin_kernel, x)


def exp(x):
    """e^x, elementwise (twin: ``np.exp``)."""
    return _unary(_exp_kernel, x)


def arctan2(y, x):
    """The angle of (x, y) in (-pi, pi], broadcast (twin: ``np.arctan2``)."""
    return _binary(_arctan2_kernel, y, x)


def hypot(a, b):
    """sqrt(a^2 + b^2) without overflow, broadcast (twin: ``np.hypot``)."""
    return _binary(_hypot_kernel, a, b)


def wrap_angle(a):
    """a wrapped into (-pi, pi]: atan2(sin a, cos a), elementwise."""
    return arctan2(sin(a), cos(a))
