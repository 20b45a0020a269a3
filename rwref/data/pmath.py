"""Portable math for the synthetic world: the same bits on every x86-64 CPU we run on.

Why this file exists
--------------------
Two parts of NumPy pick their code at run time by CPU:

* the float64 ``sin``, ``cos``, ``tan``, ``arctan``, ``arctan2``, ``arcsin``, ``exp``
  ... loops: vectorised (SVML-style) implementations on an AVX-512 machine, the C
  library (glibc's ``libm``) on an AVX2-only machine;
* matrix products (``@``, ``np.dot``, ``np.linalg``): OpenBLAS chooses its kernels
  for the CPU (SkylakeX, Haswell/Zen, ...), with different blocking and FMA use.

Both are accurate, but they do not agree in the last bit, and the synthetic world
(``rwref.data.synth``) feeds such values into camera rotations, agent headings, ego
paths and ray casting: a data set generated on one CPU differed in its bytes from one
generated on the other (issue 18). Everything the generator computes with these
operations goes through this module instead.

* **Transcendentals**: elementwise loops compiled by Numba that call the C library's
  scalar function (Numba lowers ``math.sin`` to a call of ``sin`` in the process's
  libm). glibc selects one implementation for every CPU that has FMA and AVX2 (all the
  machines this project runs on, AVX-512 or not). With ``NUMBA_DISABLE_JIT=1`` the
  loop runs in Python and ``math.sin`` calls the same libm function. The NumPy twin of
  each is the ufunc of the same name: bitwise equal on an AVX2 machine, within a few
  ulp on an AVX-512 one (``tests/data/test_pmath.py``). ``hypot`` is here so
  that the generator takes all its geometry from one place.
* **Products of small matrices**: :func:`rotate_rows`, :func:`dot_rows`,
  :func:`compose` and :func:`invert_rigid` write the sums out term by term with
  NumPy's elementwise multiply and add, which round every operation the IEEE way on
  every CPU (no FMA contraction, a fixed order). Their twins are ``@`` and
  ``np.linalg.inv``.

How it was checked on one machine: the smoke set generated with OpenBLAS forced onto
another kernel (``OPENBLAS_CORETYPE=Sandybridge``) and with NumPy's AVX/AVX2/FMA
loops switched off (``NPY_DISABLE_CPU_FEATURES``) is byte-identical to the default
one (``tests/data/test_checksums.py``); before this module, the BLAS kernel alone
changed 109 of its 297 files.

Shapes: the transcendentals take array-likes (broadcast for the two-argument ones)
and return float64 of the broadcast shape; a 0-d input gives a NumPy float64 scalar,
as the ufuncs do. The matrix helpers state theirs.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["sin", "cos", "tan", "arctan", "arcsin", "exp", "arctan2", "hypot", "wrap_angle",
           "rotate_rows", "dot_rows", "compose", "invert_rigid"]
TRANSCENDENTALS = ("sin", "cos", "tan", "arctan", "arcsin", "exp", "arctan2", "hypot")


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


# --- small matrix products without BLAS -----------------------------------------------

def rotate_rows(v, M) -> np.ndarray:
    """Rows of ``v`` (..., k) times ``M``^T (m, k): ``v @ M.T``, term by term (twin: ``@``).

    out[..., i] = sum_j v[..., j] M[i, j], summed in the order j = 0, 1, ...
    """
    v = np.asarray(v, dtype=np.float64)
    M = np.asarray(M, dtype=np.float64)
    if M.ndim != 2 or v.shape[-1] != M.shape[1]:
        raise ValueError(f"rotate_rows: v {v.shape} and M {M.shape} do not fit (v @ M.T)")
    out = np.empty(v.shape[:-1] + (M.shape[0],))
    for i in range(M.shape[0]):
        acc = v[..., 0] * M[i, 0]
        for j in range(1, M.shape[1]):
            acc = acc + v[..., j] * M[i, j]
        out[..., i] = acc
    return out


def dot_rows(a, b) -> np.ndarray:
    """sum_j a[..., j] b[..., j] (broadcast), term by term (twin: ``np.einsum('...j,...j')``)."""
    a, b = np.broadcast_arrays(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    acc = a[..., 0] * b[..., 0]
    for j in range(1, a.shape[-1]):
        acc = acc + a[..., j] * b[..., j]
    return acc


def compose(*mats) -> np.ndarray:
    """``mats[0] @ mats[1] @ ...`` of square matrices (n, n), term by term (twin: ``@``)."""
    if not mats:
        raise ValueError("compose: need at least one matrix")
    out = np.asarray(mats[0], dtype=np.float64)
    for m in mats[1:]:
        m = np.asarray(m, dtype=np.float64)
        if m.ndim != 2 or m.shape != out.shape or m.shape[0] != m.shape[1]:
            raise ValueError(f"compose: matrices must be square and alike, got {out.shape} and {m.shape}")
        out = rotate_rows(out, m.T)
    return out


def invert_rigid(T) -> np.ndarray:
    """Inverse of a rigid 4x4 [[R, t], [0, 1]]: [[R^T, -R^T t], [0, 1]] (twin: ``np.linalg.inv``)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"invert_rigid: expected (4, 4), got {T.shape}")
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -rotate_rows(T[:3, 3], T[:3, :3].T)
    return out
