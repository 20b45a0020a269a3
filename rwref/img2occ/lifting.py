"""2D -> 3D lifting: every voxel centre picks up the image features of the cameras that see it.

The paper "interpolates the 2D features into 3D space using the known intrinsic
and extrinsic parameters". We do the simplest version of that (as in MonoScene's
FLoSP or SimpleOccupancy): project each voxel centre p_n into every camera v
(``geometry.lifting_coords``: feature-map pixels (u/s, v/s), in front of the
camera), sample the feature map F_v bilinearly there, and average over the
cameras that see the voxel.

Forward, for voxel n and channel c:

    s_v[n, c]  = bilinear(F_v, coords_v[n])[c]          (``rwref.nn.bilinear``)
    m_v[n]     = in_front_v[n] and valid_v[n]           (valid: inside the centre rectangle)
    k[n]       = sum_v m_v[n]                           (cameras that see voxel n)
    vol[c, n]  = sum_v m_v[n] s_v[n, c] / max(k[n], 1)  (0 where no camera sees it)

Backward (the coordinates are constants of the rig: no gradient to them):

    ds_v[n, c] = m_v[n] dvol[c, n] / max(k[n], 1)
    dF_v       = bilinear^T(ds_v)                        (a scatter-add onto 4 pixels)

Non-differentiable points: none in the features (the map is linear in F). The
visibility mask is a step function of the geometry only.

Shapes: features (V, C, Hf, Wf), coords (V, N, 2), in_front (V, N) bool ->
vol (C, N), count (N,) int.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..nn.bilinear import bilinear_sample_backward, bilinear_sample_forward
from ..nn.checks import check_array, check_shape

__all__ = ["lift_forward", "lift_backward", "LiftCache", "LiftGrads"]


class LiftCache(NamedTuple):
    bilinear: tuple        # BilinearSampleCache
    weights: np.ndarray    # (V, N) m_v[n] / max(k[n], 1)


class LiftGrads(NamedTuple):
    dfeatures: np.ndarray  # (V, C, Hf, Wf)


def lift_forward(features: np.ndarray, coords: np.ndarray, in_front: np.ndarray):
    """Average the bilinear samples of the cameras that see each voxel.

    Returns ``((vol (C, N), count (N,) int64), LiftCache)``.
    """
    dims = check_array("features", features, ("V", "C", "Hf", "Wf"))
    check_array("coords", coords, ("V", "N", 2), dims, finite=False)
    check_shape("in_front", in_front, ("V", "N"), dims)
    if in_front.dtype != bool:
        raise TypeError(f"in_front: expected a bool mask, got {in_front.dtype}")
    # Points behind a camera carry sentinel coordinates; park every unusable
    # sample far outside the map so the sampler marks it invalid.
    safe = np.where(in_front[..., None] & np.isfinite(coords), coords, -1e6)
    (samples, valid), bcache = bilinear_sample_forward(features, safe.astype(features.dtype))
    seen = valid & in_front                                   # (V, N)
    count = seen.sum(axis=0)
    weights = (seen / np.maximum(count, 1)[None, :]).astype(features.dtype)
    vol = np.einsum("vn,vnc->cn", weights, samples)
    return (np.ascontiguousarray(vol), count.astype(np.int64)), LiftCache(bcache, weights)


def lift_backward(dvol: np.ndarray, cache: LiftCache) -> LiftGrads:
    """dvol (C, N) -> LiftGrads(dfeatures (V, C, Hf, Wf))."""
    V, N = cache.weights.shape
    C = cache.bilinear.shape[1]
    check_array("dvol", dvol, (C, N), finite=False)
    dsamples = cache.weights[:, :, None] * dvol.T[None, :, :]  # (V, N, C)
    g = bilinear_sample_backward(dsamples.astype(cache.weights.dtype), cache.bilinear)
    return LiftGrads(g.dfeatures)
