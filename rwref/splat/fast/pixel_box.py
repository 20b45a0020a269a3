"""The per-Gaussian sigma cut and pixel box of the Numba compositor (Eq. 4-5).

A Gaussian's alpha o exp(-sigma) falls below the 1/255 skip threshold for every
pixel outside a box around its mean, so the compositor (``composite_numba``) only
visits the pixels of that box. This file computes the cut and the box, in
float64 (``cut_and_box``, NumPy, the reference; ``cut_and_box_numba``, its parallel
twin, which the compositor calls). Like the skip itself it changes no output: a
pixel outside the box would have been skipped anyway.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

__all__ = ["cut_and_box", "cut_and_box_numba", "pixel_range"]

_CUT_MARGIN = 1e-3
_BOX_INFLATE = 1.01      # the pixel box uses a 1 % larger sigma than the cut, plus 1 px
# Box test only for conics with (a + c)^2 / (4 det) <= this, i.e. condition number <~ 1e4:
# float32 sigma is then off by < 2e-3 sigma, well inside the 1 % inflation of the box.
_MAX_ANISOTROPY = 2.5e3


def cut_and_box(conics: np.ndarray, opacities: np.ndarray):
    """Per Gaussian: the sigma cut and the half-sizes (px) of the box outside of which
    every pixel has sigma > cut. float64, shape (N,) each.

    cut = log(255 o) + 1e-3: sigma > cut implies o exp(-sigma) < 1/255 (exactly,
    whatever the rounding of sigma). The set {d : 1/2 d^T Q d <= s} of a positive
    definite Q has the bounding box |dx| <= sqrt(2 s (Q^-1)_00), |dy| <= sqrt(2 s
    (Q^-1)_11). We use s = 1.01 cut and widen the box by one pixel, which leaves a
    margin far above the rounding of sigma as long as Q is not too anisotropic;
    for very anisotropic or indefinite Q the box is the whole tile (inf). A
    negative cut (o < 1/255) gives an empty box (-1).
    """
    a, b, c = (conics[:, k].astype(np.float64) for k in range(3))
    with np.errstate(divide="ignore", invalid="ignore"):
        cut = np.log(255.0 * opacities.astype(np.float64)) + _CUT_MARGIN
        det = a * c - b * b
        ok = (det > 0) & (a > 0) & (c > 0) & ((a + c) ** 2 <= 4.0 * _MAX_ANISOTROPY * det)
        s = _BOX_INFLATE * np.maximum(cut, 0.0)
        hx = np.where(ok, np.sqrt(2.0 * s * c / np.where(ok, det, 1.0)), np.inf)
        hy = np.where(ok, np.sqrt(2.0 * s * a / np.where(ok, det, 1.0)), np.inf)
    hx[cut < 0] = -1.0
    hy[cut < 0] = -1.0
    return cut, hx, hy


@njit(parallel=True, cache=True)
def _cut_and_box_kernel(conics, opacities, cut, hx, hy):
    for g in prange(conics.shape[0]):
        a, b, c = np.float64(conics[g, 0]), np.float64(conics[g, 1]), np.float64(conics[g, 2])
        cut_g = np.log(255.0 * np.float64(opacities[g])) + _CUT_MARGIN
        det = a * c - b * b
        ok = det > 0 and a > 0 and c > 0 and (a + c) * (a + c) <= 4.0 * _MAX_ANISOTROPY * det
        s = _BOX_INFLATE * max(cut_g, 0.0)
        if cut_g < 0:
            hx_g = hy_g = -1.0
        elif ok:
            hx_g, hy_g = np.sqrt(2.0 * s * c / det), np.sqrt(2.0 * s * a / det)
        else:
            hx_g = hy_g = np.inf
        cut[g], hx[g], hy[g] = cut_g, hx_g, hy_g


def cut_and_box_numba(conics: np.ndarray, opacities: np.ndarray, dtype):
    """:func:`cut_and_box` as one parallel pass, written straight in ``dtype``.

    The same float64 operations in the same order; only ``log`` may differ from
    NumPy's in the last bit, which the cut's 1e-3 margin absorbs
    (``tests/splat/fast/test_pixel_box.py``). In the two-thread (b) compositor of
    ``rwref bench splat`` the NumPy version was a serial ~1.2 ms per camera, in the
    forward and again in the backward.
    """
    n = conics.shape[0]
    cut, hx, hy = (np.empty(n, dtype) for _ in range(3))
    _cut_and_box_kernel(np.ascontiguousarray(conics), np.ascontiguousarray(opacities), cut, hx,
                        hy)
    return cut, hx, hy


@njit(cache=True, inline="always")
def pixel_range(centre, half, lo, hi):
    """Pixels i in [lo, hi) whose centre i + 0.5 may lie within centre +- half (widened 1 px)."""
    if half < 0.0:
        return lo, lo
    if not (half < 1e30):
        return lo, hi
    a = min(max(centre - half - 0.5, lo - 2.0), hi + 2.0)
    b = min(max(centre + half - 0.5, lo - 2.0), hi + 2.0)
    return max(lo, int(np.floor(a)) - 1), min(hi, int(np.floor(b)) + 2)
