"""exp(-s) on [0, 6] with plain + and * only, in float32 or float64: the compositor's G.

Both compositors evaluate G = exp(-sigma) (Eq. 1 in 2D) with this one method, the
reference (``rwref.splat.composite``) through :func:`exp_neg` here and the Numba kernel
through its twin ``exp_neg_numba``, so that they get bitwise the same G and take the
same discrete decisions (the 1/255 skip, the early stop). With ``np.exp`` they would
not: NumPy's and Numba's ``exp`` differ in the last bit for a few percent of inputs.
This file is pure NumPy: the reference imports it without importing Numba.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SIGMA_CLIP", "EXP_COEFS", "EXP32_COEFS", "exp_neg"]

# exp(-s) on [0, 6] (see exp_neg): exp(-s) = 2^-k exp(r), r = k ln2 - s, |r| <= ln2 / 2.
_INV_LN2 = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01     # ln 2 split in two (Cody-Waite): k * _LN2_HI is exact
_LN2_LO = 1.90821492927058770002e-10
EXP_COEFS = tuple(1.0 / float(np.prod(np.arange(1, n + 1, dtype=np.float64))) for n in range(14))
SIGMA_CLIP = 6.0   # o exp(-6) < 1/255 for every o <= 1: beyond this G is never used
# The float32 version: ln 2 = _LN2_HI_32 + _LN2_LO_32 with _LN2_HI_32 exact in 9 bits (so
# k * _LN2_HI_32 is exact for k <= 9), and the Taylor polynomial up to degree 7
# (truncation < 6e-9 relative for |r| <= 0.35, a tenth of a float32 ulp).
_INV_LN2_32 = np.float32(_INV_LN2)
_LN2_HI_32 = np.float32(0.693359375)
_LN2_LO_32 = np.float32(-2.12194440e-4)
EXP32_COEFS = tuple(np.float32(c) for c in EXP_COEFS[:8])
_POW2_STEPS = ((8.0, 2.0 ** -8), (4.0, 2.0 ** -4), (2.0, 2.0 ** -2), (1.0, 2.0 ** -1))
_EXP_CONSTANTS = {np.dtype(np.float64): (_INV_LN2, _LN2_HI, _LN2_LO, EXP_COEFS),
                  np.dtype(np.float32): (_INV_LN2_32, _LN2_HI_32, _LN2_LO_32, EXP32_COEFS)}


def exp_neg(s, dtype=np.float64):
    """exp(-s) for s in [0, 6] in ``dtype``, with plain + and * only: to 1 ulp in
    float64, to 1.25 ulp in float32 (``tests/splat/fast/test_exp_neg.py``).

    Why not ``np.exp``: NumPy's and Numba's ``exp`` differ in the last bit for
    a few percent of inputs, and a one-bit difference in alpha can flip a skip
    or stop decision, or grow by 1/(1 - alpha) <= 1000 in the backward. This
    function is evaluated with the same operations in both backends, so G is
    bitwise equal. Method: k = round(s / ln2), r = k ln2 - s (two-part ln2),
    exp(r) by its Taylor polynomial (float64: degree 13, truncation < 1e-17 for
    |r| <= 0.35; float32: degree 7, all in float32 arithmetic), times 2^-k built
    from exact powers of two (k <= 9).

    Why float32 in float32: the Numba forward spends about a tenth of its time on
    exp, and in float32 a SIMD register holds twice the values and the polynomial
    is half as long (``rwref bench splat``; docs/performance.md).
    """
    dtype = np.dtype(dtype)
    if dtype not in _EXP_CONSTANTS:
        raise TypeError(f"exp_neg: dtype must be float32 or float64, got {dtype}")
    # In float32 every constant is a float32, so that no step is widened to float64.
    inv_ln2, ln2_hi, ln2_lo, coefs = _EXP_CONSTANTS[dtype]
    s = np.asarray(s, dtype=dtype)
    k = np.floor(s * inv_ln2 + dtype.type(0.5))
    r = (k * ln2_hi - s) + k * ln2_lo
    p = np.full_like(s, coefs[-1])
    for c in coefs[-2::-1]:                # Horner, from the highest degree down
        p = p * r + c
    return p * _pow2_neg(k)


def _pow2_neg(k):
    """2^-k for integer-valued k in [0, 15], as products of exact powers of two."""
    dt = k.dtype.type
    scale = np.ones_like(k)
    for step, factor in _POW2_STEPS:
        big = k >= dt(step)
        scale = np.where(big, scale * dt(factor), scale)
        k = np.where(big, k - dt(step), k)
    return scale
