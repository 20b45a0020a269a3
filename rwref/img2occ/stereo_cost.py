"""Temporal stereo matching cost: BEVStereo4D's idea in its smallest form (the NumPy reference).

The paper's backbone is BEVStereo4D, which sharpens the per-pixel depth
distribution with a matching cost between the current keyframe and the
previous one. For every feature pixel of the current frame and every depth
hypothesis, the pixel's ray point at that depth is seen by the previous camera
somewhere; if the hypothesis is right, the previous frame's features there
look like the current ones. This op computes that cost volume, per camera v.

Geometry (DESIGN.md §4: OpenCV camera frame, pixel centres at index + 0.5;
K (zero skew) is the intrinsics of the *feature map*, i.e. the image K with
its first two rows divided by the encoder stride; R, t = T_prev_from_cur):

    u = j + 0.5,  v = i + 0.5                      current pixel (i, j)
    r = K^-1 [u, v, 1] = [(u - cx) / fx, (v - cy) / fy, 1]
    X = d r,  X' = R X + t = d (a + t / d),  a = R r
    z' = d (a_z + t_z / d)                         depth in the previous camera
    n  = (a_xy + t_xy / d) / (a_z + t_z / d)        = X'_xy / z'
    u' = u + fx (n_x - r_x),  v' = v + fy (n_y - r_y)
       (= fx n_x + cx, fy n_y + cy; written as an offset from (u, v) so that a
        static camera, R = I and t = 0, lands *exactly* on its own pixel
        centres for any K and d: otherwise round-off of ~1e-15 px would push
        the border pixels out of the validity rectangle below)

Sampling and cost (``rwref.nn.bilinear``'s convention and validity rule):

    valid[v, d, i, j] = z' > near  and  0.5 <= u' <= W - 0.5  and  0.5 <= v' <= H - 0.5
    warped[v, c, d, i, j] = bilinear(feat_prev[v, c], (u', v'))   (0 where not valid)
    cost[v, d, i, j] = (1/C) sum_c feat_cur[v, c, i, j] warped[v, c, d, i, j]

Backward. The coordinates (u', v') depend only on K, T and the depths: rig
geometry and ego poses, which are not learned, so there is no gradient for
them. The cost is bilinear in (feat_cur, feat_prev), hence its gradients are
exact everywhere (no non-differentiable points in the features; the validity
mask and the interpolation cells are step functions of the geometry only).
With g = dcost and, for sample s = (d, i, j), the 4 corners p_k(s) with
weights w_k(s) ((1-a)(1-b), a(1-b), (1-a)b, ab, all 0 where not valid):

    warped[c, s]     = sum_k w_k(s) feat_prev[c, p_k(s)]         = (A F)[s, c]
    dfeat_cur[c, i, j] = (1/C) sum_d g[d, i, j] warped[c, d, i, j]
    dwarped[c, s]    = (1/C) g[s] feat_cur[c, i, j]
    dfeat_prev[c, p] = sum_s sum_k [p_k(s) = p] w_k(s) dwarped[c, s]  = (A^T dwarped)[p, c]

The last line is the scatter-add: d/dfeat_prev[c, p] of L = sum_s dwarped[c, s]
warped[c, s] picks out every (sample, corner) pair that read pixel p, with the
weight it read it with; pixels read by many samples (and many depths) sum up.
In matrix form the gather is A (D*H*W, H*W) with 4 entries per row, and its
adjoint is the transpose. ``bilinear_sample_backward`` computes exactly A^T ds;
its coordinate gradient is discarded here (the geometry is not learned).

Shapes: feat_cur, feat_prev (V, C, H, W) float32 or float64 (the same dtype),
K (V, 3, 3), T_prev_from_cur (V, 4, 4), depths (D,) metres > 0
-> cost (V, D, H, W) in the features' dtype, valid (V, D, H, W) bool.
The geometry is computed in float64 whatever the features' dtype.
The Numba twin with the same signature is ``fast/stereo_cost_numba.py``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..nn.bilinear import (BilinearSampleCache, bilinear_sample_backward,
                           bilinear_sample_forward)
from ..core.checks import check_array, check_shape
from .geometry import NEAR_LIFT

__all__ = ["stereo_cost_forward", "stereo_cost_backward", "StereoCostCache", "StereoCostGrads",
           "stereo_warp_coords", "check_stereo_inputs", "NEAR_STEREO", "RIGID_TOL"]

NEAR_STEREO = NEAR_LIFT   # m: points closer than this to the previous camera plane are invalid
RIGID_TOL = 1e-5          # |R^T R - I| and |det R - 1| allowed (float32 poses carry ~1e-7 noise)


class StereoCostCache(NamedTuple):
    feat_cur: np.ndarray              # (V, C, H, W)
    warped: np.ndarray                # (V, D, H*W, C) bilinear samples of feat_prev, 0 if invalid
    sample_cache: BilinearSampleCache  # the gather (corners and weights) for its adjoint
    valid: np.ndarray                 # (V, D, H, W) bool


class StereoCostGrads(NamedTuple):
    dfeat_cur: np.ndarray             # (V, C, H, W)
    dfeat_prev: np.ndarray            # (V, C, H, W)


def check_stereo_inputs(feat_cur, feat_prev, K, T_prev_from_cur, depths, near) -> dict:
    """The entry checks of both twins; returns the named sizes {V, C, H, W, D}.

    Raises ValueError naming the argument for a wrong shape, a non-finite
    value, a dtype mismatch, K with skew or non-positive focal lengths, a T
    that is not rigid, a non-positive depth or a negative near plane.
    """
    dims = check_array("feat_cur", feat_cur, ("V", "C", "H", "W"))
    check_array("feat_prev", feat_prev, ("V", "C", "H", "W"), dims)
    if feat_prev.dtype != feat_cur.dtype:
        raise ValueError(f"feat_prev: dtype {feat_prev.dtype} differs from feat_cur's "
                         f"{feat_cur.dtype}")
    if min(dims["C"], dims["H"], dims["W"]) == 0:
        raise ValueError(f"feat_cur: empty feature map of shape {feat_cur.shape}")
    check_array("K", K, ("V", 3, 3), dims, floating=False)
    check_array("T_prev_from_cur", T_prev_from_cur, ("V", 4, 4), dims, floating=False)
    check_array("depths", depths, ("D",), dims, floating=False)
    K = np.asarray(K, np.float64)
    if not ((K[:, 0, 0] > 0).all() and (K[:, 1, 1] > 0).all()):
        raise ValueError("K: focal lengths fx = K[:, 0, 0] and fy = K[:, 1, 1] must be > 0")
    if (K[:, 0, 1] != 0).any() or (K[:, 1, 0] != 0).any() or \
            not np.array_equal(K[:, 2], np.broadcast_to([0.0, 0.0, 1.0], K[:, 2].shape)):
        raise ValueError("K: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)")
    T = np.asarray(T_prev_from_cur, np.float64)
    if not np.array_equal(T[:, 3], np.broadcast_to([0.0, 0.0, 0.0, 1.0], T[:, 3].shape)):
        raise ValueError("T_prev_from_cur: the last row must be [0, 0, 0, 1]")
    R = T[:, :3, :3]
    ortho = np.abs(np.einsum("vki,vkj->vij", R, R) - np.eye(3)).max(initial=0.0)
    det = np.abs(np.linalg.det(R) - 1.0).max(initial=0.0) if len(R) else 0.0
    if ortho > RIGID_TOL or det > RIGID_TOL:
        raise ValueError(f"T_prev_from_cur: not a rigid transform (max |R^T R - I| = {ortho:.3g}, "
                         f"max |det R - 1| = {det:.3g}, allowed {RIGID_TOL:g})")
    if (np.asarray(depths) <= 0).any():
        bad = int(np.argmax(np.asarray(depths) <= 0))
        raise ValueError(f"depths: every depth must be > 0, got {depths[bad]!r} at index {bad}")
    if not (np.isfinite(near) and near >= 0):
        raise ValueError(f"near: expected a finite value >= 0, got {near!r}")
    return dims


def stereo_warp_coords(K, T_prev_from_cur, depths, H: int, W: int, near: float = NEAR_STEREO):
    """Where the previous camera sees each (depth, pixel) ray point (module docstring).

    K (V, 3, 3), T_prev_from_cur (V, 4, 4), depths (D,) -> (coords (V, D, H, W, 2) as
    (u', v') pixels of the previous frame, float64; in_front (V, D, H, W) bool: z' > near).
    Where not in front the coordinates are meaningless (set to -1, outside the map).
    Evaluated in the order the Numba twin uses, so both give the same bits.
    """
    check_shape("K", K, ("V", 3, 3))
    check_shape("T_prev_from_cur", T_prev_from_cur, (K.shape[0], 4, 4))
    check_shape("depths", depths, ("D",))
    K = np.asarray(K, np.float64)[:, None, None, None]          # (V, 1, 1, 1, 3, 3)
    T = np.asarray(T_prev_from_cur, np.float64)[:, None, None, None]
    d = np.asarray(depths, np.float64)[None, :, None, None]     # (1, D, 1, 1)
    fx, fy, cx, cy = K[..., 0, 0], K[..., 1, 1], K[..., 0, 2], K[..., 1, 2]
    u = (np.arange(W, dtype=np.float64) + 0.5)[None, None, None, :]
    v = (np.arange(H, dtype=np.float64) + 0.5)[None, None, :, None]
    rx, ry = (u - cx) / fx, (v - cy) / fy                       # (V, 1, 1, W), (V, 1, H, 1)
    ax = T[..., 0, 0] * rx + T[..., 0, 1] * ry + T[..., 0, 2]   # a = R r (r_z = 1)
    ay = T[..., 1, 0] * rx + T[..., 1, 1] * ry + T[..., 1, 2]
    az = T[..., 2, 0] * rx + T[..., 2, 1] * ry + T[..., 2, 2]
    den = az + T[..., 2, 3] / d                                 # z' / d, (V, D, H, W)
    in_front = d * den > near
    den = np.where(in_front, den, 1.0)                          # no division by ~0 behind
    nx = (ax + T[..., 0, 3] / d) / den
    ny = (ay + T[..., 1, 3] / d) / den
    up = u + fx * (nx - rx)
    vp = v + fy * (ny - ry)
    coords = np.stack([np.where(in_front, up, -1.0), np.where(in_front, vp, -1.0)], axis=-1)
    return coords, in_front


def stereo_cost_forward(feat_cur: np.ndarray, feat_prev: np.ndarray, K: np.ndarray,
                        T_prev_from_cur: np.ndarray, depths: np.ndarray,
                        near: float = NEAR_STEREO):
    """Matching cost of the current features against the previous frame warped per depth.

    feat_cur, feat_prev (V, C, H, W); K (V, 3, 3) of the feature map; T_prev_from_cur
    (V, 4, 4) rigid; depths (D,) > 0 -> ((cost (V, D, H, W), valid (V, D, H, W) bool),
    StereoCostCache). Invalid samples give cost 0 (module docstring for the maths).
    """
    dims = check_stereo_inputs(feat_cur, feat_prev, K, T_prev_from_cur, depths, near)
    V, C, H, W, D = dims["V"], dims["C"], dims["H"], dims["W"], dims["D"]
    coords, _ = stereo_warp_coords(K, T_prev_from_cur, depths, H, W, near)
    # Points behind the previous camera carry coords -1: the sampler's own rule makes them invalid.
    (warped, valid), sample_cache = bilinear_sample_forward(feat_prev, coords.reshape(V, -1, 2))
    warped = warped.astype(feat_cur.dtype, copy=False).reshape(V, D, H * W, C)
    cost = np.einsum("vdpc,vcp->vdp", warped, feat_cur.reshape(V, C, H * W)) / C
    valid = valid.reshape(V, D, H, W)
    return (cost.reshape(V, D, H, W), valid), StereoCostCache(feat_cur, warped, sample_cache,
                                                               valid)


def stereo_cost_backward(dcost: np.ndarray, cache: StereoCostCache) -> StereoCostGrads:
    """dcost (V, D, H, W) -> StereoCostGrads(dfeat_cur, dfeat_prev), each (V, C, H, W).

    dfeat_cur = (1/C) sum_d dcost warped;  dfeat_prev = A^T ((1/C) dcost feat_cur), the
    scatter-add of the gather (module docstring). ``valid`` has no cotangent.
    """
    feat_cur, warped, sample_cache, valid = cache
    V, C, H, W = feat_cur.shape
    D = valid.shape[1]
    check_array("dcost", dcost, (V, D, H, W), finite=False)
    g = dcost.reshape(V, D, H * W).astype(feat_cur.dtype, copy=False) / C
    dfeat_cur = np.einsum("vdp,vdpc->vcp", g, warped).reshape(V, C, H, W)
    # dwarped[v, d, p, c] = g[v, d, p] feat_cur[v, c, p], laid out as the sampler's (V, N, C)
    dwarped = g[..., None] * feat_cur.reshape(V, C, H * W).transpose(0, 2, 1)[:, None]
    dfeat_prev = bilinear_sample_backward(dwarped.reshape(V, D * H * W, C), sample_cache).dfeatures
    return StereoCostGrads(dfeat_cur, dfeat_prev.astype(feat_cur.dtype, copy=False))
