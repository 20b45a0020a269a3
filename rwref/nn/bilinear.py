"""Bilinear sampling of feature maps at continuous pixel coordinates.

Used by Img2Occ's 2D -> 3D lifting: every voxel centre is projected into each
camera (u = fx x/z + cx, DESIGN.md §4) and picks up the image features there.

Convention (DESIGN.md §4): pixel (row i, column j) has its centre at
(u, v) = (j + 0.5, i + 0.5); u runs along W (columns), v along H (rows).
So u = 0.5 is exactly column 0. In index space a sample sits at

    x = u - 0.5,  y = v - 0.5,   j0 = floor(x), j1 = j0 + 1, a = x - j0,
                                 i0 = floor(y), i1 = i0 + 1, b = y - i0

    s[c] = (1-a)(1-b) F[c,i0,j0] + a(1-b) F[c,i0,j1] + (1-a) b F[c,i1,j0] + a b F[c,i1,j1]

Validity: a sample is valid iff 0.5 <= u <= W - 0.5 and 0.5 <= v <= H - 0.5,
i.e. it lies inside the rectangle spanned by the outermost pixel centres, so
all four neighbours exist (no padding mode is needed). On the right/bottom
border (x = W - 1) we take j0 = W - 2, a = 1 so j1 stays in range; the value is
the same. Invalid samples are 0 and get zero gradient (to features and coords).

Backward (docs/derivations/bilinear.md), ds = dL/ds (B, N, C):

    dF[c, i0, j0] += (1-a)(1-b) ds[c]   (and likewise for the other 3 corners; scatter-add)
    du = sum_c ds[c] [(1-b)(F[c,i0,j1] - F[c,i0,j0]) + b (F[c,i1,j1] - F[c,i1,j0])]
    dv = sum_c ds[c] [(1-a)(F[c,i1,j0] - F[c,i0,j0]) + a (F[c,i1,j1] - F[c,i0,j1])]

Non-differentiable points (the gradient w.r.t. coords jumps there; the
function is continuous at the first, discontinuous at the second):
  * u - 0.5 or v - 0.5 an integer (crossing a pixel-centre line changes the
    interpolation cell; the one-sided derivatives differ);
  * the validity border u in {0.5, W - 0.5}, v in {0.5, H - 0.5}, where the
    sample jumps to 0.
The gradient w.r.t. features is linear and exact everywhere.

Shapes: features (B, C, H, W), coords (B, N, 2) as (u, v) pixels
-> samples (B, N, C), valid (B, N) bool. Fully vectorised over N.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .checks import check_array

__all__ = ["bilinear_sample_forward", "bilinear_sample_backward", "BilinearSampleCache",
           "BilinearSampleGrads", "valid_coords"]


class BilinearSampleCache(NamedTuple):
    features_hwc: np.ndarray   # (B, H, W, C) channels-last copy, for row gathers
    i0: np.ndarray             # (B, N) int, top row (0 for invalid samples)
    j0: np.ndarray             # (B, N) int, left column
    i1: np.ndarray             # (B, N) int, bottom row
    j1: np.ndarray             # (B, N) int, right column
    a: np.ndarray              # (B, N) horizontal weight x - j0 (0 for invalid)
    b: np.ndarray              # (B, N) vertical weight y - i0
    valid: np.ndarray          # (B, N) bool


class BilinearSampleGrads(NamedTuple):
    dfeatures: np.ndarray      # (B, C, H, W)
    dcoords: np.ndarray        # (B, N, 2)


def valid_coords(coords: np.ndarray, H: int, W: int) -> np.ndarray:
    """(B, N) bool: 0.5 <= u <= W - 0.5 and 0.5 <= v <= H - 0.5 (borders included)."""
    u, v = coords[..., 0], coords[..., 1]
    return (u >= 0.5) & (u <= W - 0.5) & (v >= 0.5) & (v <= H - 0.5)


def _cell(t: np.ndarray, size: int):
    """Left index and weight of index-space coordinate t in [0, size - 1].

    floor(t), except that the last centre t = size - 1 uses the cell to its left
    (weight 1) so the right neighbour stays inside the map.
    """
    lo = np.clip(np.floor(t), 0, max(size - 2, 0)).astype(np.intp)
    hi = np.minimum(lo + 1, size - 1)          # size == 1: hi == lo, weight is 0 anyway
    return lo, hi, (t - lo).astype(t.dtype, copy=False)


def bilinear_sample_forward(features: np.ndarray, coords: np.ndarray):
    """Sample features (B, C, H, W) at coords (B, N, 2) = (u, v) pixels.

    Returns ``((samples (B, N, C), valid (B, N) bool), cache)``. Invalid samples
    (outside the pixel-centre rectangle) are 0.
    """
    dims = check_array("features", features, ("B", "C", "H", "W"))
    check_array("coords", coords, ("B", "N", 2), dims)
    B, C, H, W = features.shape
    if H == 0 or W == 0:
        raise ValueError(f"features: empty feature map of shape {features.shape}")
    valid = valid_coords(coords, H, W)
    # Invalid samples are moved to (0, 0) with zero weights, so the gathers below
    # stay in range and the result is exactly 0 without any branching.
    x = np.where(valid, coords[..., 0] - 0.5, 0)
    y = np.where(valid, coords[..., 1] - 0.5, 0)
    j0, j1, a = _cell(x, W)
    i0, i1, b = _cell(y, H)
    keep = valid.astype(coords.dtype)
    a, b = a * keep, b * keep
    fhwc = np.ascontiguousarray(features.transpose(0, 2, 3, 1))   # (B, H, W, C)
    bidx = np.arange(B)[:, None]                                   # (B, 1) broadcasts over N
    w = lambda t: t[..., None]                                     # (B, N) -> (B, N, 1)
    samples = (w((1 - a) * (1 - b)) * fhwc[bidx, i0, j0] + w(a * (1 - b)) * fhwc[bidx, i0, j1]
               + w((1 - a) * b) * fhwc[bidx, i1, j0] + w(a * b) * fhwc[bidx, i1, j1])
    samples = samples * w(keep)
    return (samples, valid), BilinearSampleCache(fhwc, i0, j0, i1, j1, a, b, valid)


def bilinear_sample_backward(dsamples: np.ndarray, cache: BilinearSampleCache
                             ) -> BilinearSampleGrads:
    """dfeatures by scatter-add of the 4 corner weights; dcoords from the cell slopes.

    ``dsamples`` (B, N, C) is the cotangent of ``samples`` only (``valid`` is
    boolean and not differentiable).
    """
    fhwc, i0, j0, i1, j1, a, b, valid = cache
    B, H, W, C = fhwc.shape
    check_array("dsamples", dsamples, i0.shape + (C,), finite=False)
    ds = dsamples * valid[..., None]                              # invalid: no gradient
    w = lambda t: t[..., None]

    # dfeatures: each sample adds weight * ds to its 4 neighbours. np.add.at
    # accumulates when several samples share a pixel (a plain += would not).
    flat = lambda i, j: ((np.arange(B)[:, None] * H + i) * W + j).reshape(-1)
    rows = np.concatenate([flat(i0, j0), flat(i0, j1), flat(i1, j0), flat(i1, j1)])
    vals = np.concatenate([(w((1 - a) * (1 - b)) * ds).reshape(-1, C),
                           (w(a * (1 - b)) * ds).reshape(-1, C),
                           (w((1 - a) * b) * ds).reshape(-1, C),
                           (w(a * b) * ds).reshape(-1, C)])
    dF = np.zeros((B * H * W, C), dtype=np.result_type(fhwc.dtype, dsamples.dtype))
    np.add.at(dF, rows, vals)
    dfeatures = dF.reshape(B, H, W, C).transpose(0, 3, 1, 2)

    # dcoords: d/du = d/dx (x = u - 0.5), the slope of the interpolant inside its cell.
    bidx = np.arange(B)[:, None]
    f00, f01 = fhwc[bidx, i0, j0], fhwc[bidx, i0, j1]
    f10, f11 = fhwc[bidx, i1, j0], fhwc[bidx, i1, j1]
    du = np.sum(ds * (w(1 - b) * (f01 - f00) + w(b) * (f11 - f10)), axis=-1)
    dv = np.sum(ds * (w(1 - a) * (f10 - f00) + w(a) * (f11 - f01)), axis=-1)
    dcoords = np.stack([du, dv], axis=-1)
    return BilinearSampleGrads(np.ascontiguousarray(dfeatures), dcoords)
