"""exp(-s) in Numba, bitwise equal to the NumPy reference ``composite_numpy.exp_neg``.

The compositor's alpha test (o exp(-sigma) >= 1/255) and its early stop are
discrete decisions: a last-bit difference in exp between the two backends could
flip one and change a pixel. So both evaluate the same Cody-Waite reduction and
degree-13 polynomial with the same float64 operations in the same order
(see ``composite_numpy.exp_neg``: it is accurate to 1 ulp on [0, 6]), and the
parity test ``test_exp_neg_twins_are_bitwise_equal_and_accurate`` compares them
bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .composite_numpy import _INV_LN2, _LN2_HI, _LN2_LO, EXP_COEFS

__all__ = ["exp_neg_scalar", "exp_neg_numba"]

_C = EXP_COEFS


@njit(cache=True, inline="always")
def exp_neg_scalar(s):
    """Scalar twin of composite_numpy.exp_neg: the same operations in the same order
    (Numba does not contract a * b + c into an FMA, so the results are bitwise equal)."""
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


@njit(cache=True)
def exp_neg_numba(s):
    """exp_neg over a float64 array (for the parity test of the twin)."""
    out = np.empty_like(s)
    for i in range(s.shape[0]):
        out[i] = exp_neg_scalar(s[i])
    return out
