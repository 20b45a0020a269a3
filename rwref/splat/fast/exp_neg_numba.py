"""exp(-s) in Numba, bitwise equal to its NumPy twin ``exp_neg.exp_neg``.

The compositor's alpha test (o exp(-sigma) >= 1/255) and its early stop are
discrete decisions: a last-bit difference in exp between the two backends could
flip one and change a pixel. So both evaluate the same Cody-Waite reduction and
Taylor polynomial with the same operations in the same order, in the working
dtype (see ``exp_neg.exp_neg``: degree 13 in float64, accurate to 1 ulp on
[0, 6]; degree 7 in float32, to 1.25 ulp), and the parity test
``test_exp_neg_twins_are_bitwise_equal_and_accurate`` compares them bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .exp_neg import (_INV_LN2, _INV_LN2_32, _LN2_HI, _LN2_HI_32, _LN2_LO, _LN2_LO_32,
                      EXP32_COEFS, EXP_COEFS)

__all__ = ["exp_neg_scalar", "exp_neg32_scalar", "exp_neg_batch", "exp_neg_numba"]

_C = EXP_COEFS
_C32 = EXP32_COEFS       # numpy float32 globals: Numba compiles them as float32 constants
_F32 = np.float32


@njit(cache=True, inline="always")
def exp_neg_scalar(s):
    """Scalar twin of exp_neg.exp_neg in float64: the same operations in the same
    order (Numba does not contract a * b + c into an FMA, so the results are bitwise equal)."""
    k = np.floor(s * _INV_LN2 + 0.5)
    r = (k * _LN2_HI - s) + k * _LN2_LO
    p = _C[13]
    p = p * r + _C[12]
    p = p * r + _C[11]
    p = p * r + _C[10]
    p = p * r + _C[9]
    p = p * r + _C[8]
    p = p * r + _C[7]
    p = p * r + _C[6]
    p = p * r + _C[5]
    p = p * r + _C[4]
    p = p * r + _C[3]
    p = p * r + _C[2]
    p = p * r + _C[1]
    p = p * r + _C[0]
    scale = 1.0
    if k >= 8.0:
        scale = scale * 2.0 ** -8
        k = k - 8.0
    if k >= 4.0:
        scale = scale * 2.0 ** -4
        k = k - 4.0
    if k >= 2.0:
        scale = scale * 2.0 ** -2
        k = k - 2.0
    if k >= 1.0:
        scale = scale * 2.0 ** -1
    return p * scale


@njit(cache=True, inline="always")
def exp_neg32_scalar(s):
    """Scalar twin of exp_neg.exp_neg in float32 (s a float32): every constant
    is a float32, so no operation is widened to float64."""
    k = np.floor(s * _INV_LN2_32 + _F32(0.5))
    r = (k * _LN2_HI_32 - s) + k * _LN2_LO_32
    p = _C32[7]
    p = p * r + _C32[6]
    p = p * r + _C32[5]
    p = p * r + _C32[4]
    p = p * r + _C32[3]
    p = p * r + _C32[2]
    p = p * r + _C32[1]
    p = p * r + _C32[0]
    scale = _F32(1.0)
    if k >= _F32(8.0):
        scale = scale * _F32(2.0 ** -8)
        k = k - _F32(8.0)
    if k >= _F32(4.0):
        scale = scale * _F32(2.0 ** -4)
        k = k - _F32(4.0)
    if k >= _F32(2.0):
        scale = scale * _F32(2.0 ** -2)
        k = k - _F32(2.0)
    if k >= _F32(1.0):
        scale = scale * _F32(2.0 ** -1)
    return p * scale


@njit(cache=True, inline="always")
def exp_neg_batch(s, out, n):
    """out[:n] = exp(-s[:n]) in the arrays' dtype: branch-free, so LLVM vectorises the
    loop (8 float32 lanes or 4 float64 ones) and many exps are in flight at once."""
    s, out = s[:n], out[:n]             # slices: Numba knows j >= 0 (no wraparound test)
    if out.itemsize == 4:               # float32 (a constant of the array type)
        for j in range(n):
            out[j] = exp_neg32_scalar(s[j])
    else:
        for j in range(n):
            out[j] = exp_neg_scalar(s[j])


@njit(cache=True)
def exp_neg_numba(s):
    """exp_neg over a float32 or float64 array, in its dtype (for the twins' parity test)."""
    out = np.empty_like(s)
    exp_neg_batch(s, out, s.shape[0])
    return out
