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

Matrix form (how it is computed). Flatten the maps to Ff (B*H*W, C) and the
samples to (B*N, C). Then samples = A Ff, where the sparse interpolation
matrix A (B*N, B*H*W) has the 4 corner weights in row n. Its derivatives
A_u = dA/du and A_v = dA/dv have the same sparsity (weights -(1-b), (1-b), -b, b
and -(1-a), -a, (1-a), a). Backward (docs/derivations/bilinear.md), ds (B*N, C):

    dFf = A^T ds                      (the scatter-add: pixels shared by samples sum up)
    du[n] = sum_c ds[n, c] (A_u Ff)[n, c],     dv[n] = sum_c ds[n, c] (A_v Ff)[n, c]

Sparse products are several times faster here than NumPy fancy-index gathers
and ``np.add.at`` at lifting sizes (480k samples x 64 channels), and they make
"the backward of a gather is a scatter-add" literally a transpose.

Non-differentiable points (the gradient w.r.t. coords jumps there; the
function is continuous at the first, discontinuous at the second):
  * u - 0.5 or v - 0.5 an integer (crossing a pixel-centre line changes the
    interpolation cell; the one-sided derivatives differ). At such points we
    return the derivative of the cell to the right/below (left/above on the
    last centre line);
  * the validity border u in {0.5, W - 0.5}, v in {0.5, H - 0.5}, where the
    sample jumps to 0.
The gradient w.r.t. features is linear and exact everywhere.

Shapes: features (B, C, H, W), coords (B, N, 2) as (u, v) pixels
-> samples (B, N, C), valid (B, N) bool. Vectorised over B and N (no loops).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse

from ..core.checks import check_array

__all__ = ["bilinear_sample_forward", "bilinear_sample_backward", "BilinearSampleCache",
           "BilinearSampleGrads", "valid_coords"]


class BilinearSampleCache(NamedTuple):
    features_flat: np.ndarray  # (B*H*W, C) channels-last copy of the features
    corners: np.ndarray        # (B*N, 4) flat pixel index of (i0,j0), (i0,j1), (i1,j0), (i1,j1)
    a: np.ndarray              # (B*N,) horizontal weight x - j0 (0 for invalid samples)
    b: np.ndarray              # (B*N,) vertical weight y - i0
    valid: np.ndarray          # (B, N) bool
    shape: tuple               # (B, C, H, W)


class BilinearSampleGrads(NamedTuple):
    dfeatures: np.ndarray      # (B, C, H, W)
    dcoords: np.ndarray        # (B, N, 2)


def valid_coords(coords: np.ndarray, H: int, W: int) -> np.ndarray:
    """(B, N) bool: 0.5 <= u <= W - 0.5 and 0.5 <= v <= H - 0.5 (borders included)."""
    u, v = coords[..., 0], coords[..., 1]
    return (u >= 0.5) & (u <= W - 0.5) & (v >= 0.5) & (v <= H - 0.5)


def _cell(t: np.ndarray, size: int):
    """Left index, right index and weight of index-space coordinate t in [0, size - 1].

    floor(t), except that the last centre t = size - 1 uses the cell to its left
    (weight 1) so the right neighbour stays inside the map.
    """
    lo = np.clip(np.floor(t), 0, max(size - 2, 0)).astype(np.intp)
    hi = np.minimum(lo + 1, size - 1)          # size == 1: hi == lo, the weight is 0 anyway
    return lo, hi, (t - lo).astype(t.dtype, copy=False)


def _interpolation_matrix(corners: np.ndarray, weights: np.ndarray, num_pixels: int):
    """CSR matrix (B*N, B*H*W) with row n = the 4 ``weights`` (B*N, 4) at ``corners``.

    Built directly in CSR form (every row has exactly 4 stored entries), which
    avoids the sort of a COO -> CSR conversion. A repeated corner (H or W = 1)
    is a duplicate entry, which the sparse products simply sum.
    """
    n = corners.shape[0]
    indptr = np.arange(0, 4 * n + 1, 4)
    return scipy.sparse.csr_matrix((weights.reshape(-1), corners.reshape(-1), indptr),
                                   shape=(n, num_pixels))


def bilinear_sample_forward(features: np.ndarray, coords: np.ndarray):
    """Sample features (B, C, H, W) at coords (B, N, 2) = (u, v) pixels.

    Returns ``((samples (B, N, C), valid (B, N) bool), cache)``. Invalid samples
    (outside the pixel-centre rectangle) are 0.
    """
    dims = check_array("features", features, ("B", "C", "H", "W"))
    check_array("coords", coords, ("B", "N", 2), dims)
    B, C, H, W = features.shape
    N = coords.shape[1]
    if H == 0 or W == 0:
        raise ValueError(f"features: empty feature map of shape {features.shape}")
    valid = valid_coords(coords, H, W)
    # Invalid samples are moved to (0, 0) with all-zero weights, so the indices
    # stay in range and the result is exactly 0 without any branching.
    x = np.where(valid, coords[..., 0] - 0.5, 0).reshape(-1)
    y = np.where(valid, coords[..., 1] - 0.5, 0).reshape(-1)
    j0, j1, a = _cell(x, W)
    i0, i1, b = _cell(y, H)
    keep = valid.reshape(-1)
    a, b = a * keep, b * keep
    base = np.repeat(np.arange(B) * (H * W), N)                   # first pixel of each map
    corners = np.stack([i0 * W + j0, i0 * W + j1, i1 * W + j0, i1 * W + j1], axis=1)
    corners += base[:, None]                                      # (B*N, 4) flat pixel index
    weights = np.stack([(1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b], axis=1)
    weights *= keep[:, None]                                      # invalid rows: all 0
    features_flat = np.ascontiguousarray(features.transpose(0, 2, 3, 1)).reshape(-1, C)
    A = _interpolation_matrix(corners, weights, B * H * W)
    samples = np.asarray(A @ features_flat).reshape(B, N, C)
    cache = BilinearSampleCache(features_flat, corners, a, b, valid, features.shape)
    return (samples, valid), cache


def bilinear_sample_backward(dsamples: np.ndarray, cache: BilinearSampleCache
                             ) -> BilinearSampleGrads:
    """dfeatures = A^T ds (scatter-add); du, dv = rowsum(ds * (A_u F)), rowsum(ds * (A_v F)).

    ``dsamples`` (B, N, C) is the cotangent of ``samples`` only (``valid`` is
    boolean and not differentiable).
    """
    features_flat, corners, a, b, valid, (B, C, H, W) = cache
    N = valid.shape[1]
    check_array("dsamples", dsamples, (B, N, C), finite=False)
    ds = (dsamples * valid[..., None]).reshape(-1, C)             # invalid: no gradient
    keep = valid.reshape(-1)
    num_pixels = B * H * W

    weights = np.stack([(1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b], axis=1)
    weights *= keep[:, None]
    A = _interpolation_matrix(corners, weights, num_pixels)
    dF = np.asarray(A.T @ ds)                                     # (B*H*W, C)
    dfeatures = np.ascontiguousarray(dF.reshape(B, H, W, C).transpose(0, 3, 1, 2))

    # d(weights)/du and /dv; the corner order is (i0,j0), (i0,j1), (i1,j0), (i1,j1).
    wu = np.stack([-(1 - b), 1 - b, -b, b], axis=1) * keep[:, None]
    wv = np.stack([-(1 - a), -a, 1 - a, a], axis=1) * keep[:, None]
    ds_du = np.asarray(_interpolation_matrix(corners, wu, num_pixels) @ features_flat)
    ds_dv = np.asarray(_interpolation_matrix(corners, wv, num_pixels) @ features_flat)
    du = np.einsum("nc,nc->n", ds, ds_du)
    dv = np.einsum("nc,nc->n", ds, ds_dv)
    dcoords = np.stack([du, dv], axis=-1).reshape(B, N, 2)
    return BilinearSampleGrads(dfeatures, dcoords)
