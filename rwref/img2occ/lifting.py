"""2D -> 3D lifting: every voxel centre picks up the image features of the cameras that see it.

The paper "interpolates the 2D features into 3D space using the known intrinsic
and extrinsic parameters", with a BEVStereo4D backbone, which lifts features
with a per-pixel depth distribution (Lift-Splat-Shoot). We keep both ideas in
their simplest form (docs/paper-notes.md): the encoder predicts, per feature
pixel, context features f (C) and a depth distribution q over D depth bins
d_b = d_min + b Delta; every voxel centre p_n is projected into every camera
(``geometry.lifting_coords``) and reads both by bilinear interpolation.

Forward, voxel n, camera v, channel c (z_vn = the voxel's camera depth):

    [f_vn, q_vn] = bilinear([F_v, Q_v], coords_v[n])        (``rwref.nn.bilinear``)
    x_vn  = (z_vn - d_min) / Delta,  b = floor(x_vn) (clipped to D - 2),  t = x_vn - b
    w_vn  = D ((1 - t) q_vn[b] + t q_vn[b + 1])  if 0 <= x_vn <= D - 1, else 0
            ("depth evidence": 1 everywhere for a uniform q, peaked where q is)
    m_vn  = in front (z > 0.1 m) and inside the feature map (bilinear validity)
    k_n   = sum_v m_vn,    a_vn = m_vn / max(k_n, 1)
    vol[c, n] = sum_v a_vn w_vn f_vn[c]      (C channels: depth-weighted context)
    vol[C, n] = sum_v a_vn w_vn              (1 channel: the evidence itself)

A voxel no camera sees gets 0. Backward (coords, t and the masks are constants
of the rig):

    df_vn[c] = a_vn w_vn dvol[c, n]
    dw_vn    = a_vn (sum_c f_vn[c] dvol[c, n] + dvol[C, n])
    dq_vn[b] = D (1 - t) dw_vn,  dq_vn[b + 1] = D t dw_vn     (inside the range)
    dF_v = bilinear^T(df_v),  dQ_v = the same corners' scatter-add of dq_v

Non-differentiable points: none in F and Q (the map is bilinear in them); the
masks and the bin index are step functions of the geometry only.

Shapes: features (V, C, Hf, Wf), depth_probs (V, D, Hf, Wf), coords (V, N, 2),
in_front (V, N) bool, z (V, N) -> vol (C + 1, N), count (N,) int.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse

from ..nn.bilinear import bilinear_sample_forward
from ..core.checks import check_array, check_shape

__all__ = ["DepthBins", "lift_forward", "lift_backward", "LiftCache", "LiftGrads",
           "depth_bin_coords"]


class DepthBins(NamedTuple):
    """D bin centres d_min + b (d_max - d_min) / (D - 1), b = 0..D-1 (camera z, metres)."""
    d_min: float
    d_max: float
    count: int

    @property
    def step(self) -> float:
        return (self.d_max - self.d_min) / (self.count - 1)

    def centres(self) -> np.ndarray:
        return self.d_min + np.arange(self.count) * self.step


def depth_bin_coords(z: np.ndarray, bins: DepthBins):
    """(b (V, N) int, t (V, N), inside (V, N) bool): the hat-interpolation of depth z."""
    if bins.count < 2 or not bins.d_max > bins.d_min:
        raise ValueError(f"depth bins: need count >= 2 and d_max > d_min, got {bins}")
    x = (z - bins.d_min) / bins.step
    inside = (x >= 0) & (x <= bins.count - 1)
    b = np.clip(np.floor(np.where(inside, x, 0)), 0, bins.count - 2).astype(np.int64)
    t = np.where(inside, x - b, 0.0)
    return b, t, inside


class LiftCache(NamedTuple):
    bilinear: tuple        # BilinearSampleCache of the context maps F
    f: np.ndarray          # (V, N, C) sampled context
    w: np.ndarray          # (V, N) depth evidence
    a: np.ndarray          # (V, N) m / max(k, 1)
    b: np.ndarray          # (V, N) lower bin
    t: np.ndarray          # (V, N) fraction towards bin b + 1 (0 outside the range)
    inside: np.ndarray     # (V, N) bool
    C: int
    D: int


class LiftGrads(NamedTuple):
    dfeatures: np.ndarray    # (V, C, Hf, Wf)
    ddepth_probs: np.ndarray  # (V, D, Hf, Wf)


def _corner_weights(bc) -> np.ndarray:
    """(V*N, 4) bilinear weights of the corners in ``bc.corners`` (0 for invalid samples)."""
    a, b = bc.a, bc.b
    w = np.stack([(1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b], axis=1)
    return w * bc.valid.reshape(-1)[:, None]


def lift_forward(features: np.ndarray, depth_probs: np.ndarray, coords: np.ndarray,
                 in_front: np.ndarray, z: np.ndarray, bins: DepthBins):
    """Depth-weighted average over the cameras that see each voxel (module docstring).

    Returns ``((vol (C + 1, N), count (N,) int64), LiftCache)``. Only the two
    bins around each voxel's depth are read from Q (the same bilinear corners
    and weights as for F), never all D of them.
    """
    dims = check_array("features", features, ("V", "C", "Hf", "Wf"))
    check_array("depth_probs", depth_probs, ("V", bins.count, "Hf", "Wf"), dims)
    check_array("coords", coords, ("V", "N", 2), dims, finite=False)
    check_shape("in_front", in_front, ("V", "N"), dims)
    check_shape("z", z, ("V", "N"), dims)
    if in_front.dtype != bool:
        raise TypeError(f"in_front: expected a bool mask, got {in_front.dtype}")
    V, N, C, D = dims["V"], dims["N"], dims["C"], bins.count
    dt = features.dtype
    # Points behind a camera carry sentinel coordinates; park every unusable
    # sample far outside the map so the sampler marks it invalid.
    safe = np.where(in_front[..., None] & np.isfinite(coords), coords, -1e6)
    (f, valid), bcache = bilinear_sample_forward(features, safe.astype(dt))
    b, t, inside = depth_bin_coords(z, bins)
    # q at bins b and b + 1: gather the 4 corners' probabilities, weight them bilinearly
    q_flat = np.ascontiguousarray(depth_probs.transpose(0, 2, 3, 1)).reshape(-1, D).astype(dt)
    cw = _corner_weights(bcache)                              # (V*N, 4)
    bf = b.reshape(-1, 1)
    q0 = np.sum(cw * q_flat[bcache.corners, bf], axis=1).reshape(V, N)
    q1 = np.sum(cw * q_flat[bcache.corners, bf + 1], axis=1).reshape(V, N)
    w = (D * ((1 - t) * q0 + t * q1) * inside).astype(dt)
    seen = valid & in_front                                   # (V, N)
    count = seen.sum(axis=0)
    a = (seen / np.maximum(count, 1)[None, :]).astype(dt)
    aw = a * w
    vol = np.concatenate([np.einsum("vn,vnc->cn", aw, f), aw.sum(axis=0)[None]], axis=0)
    cache = LiftCache(bcache, f, w, a, b, t.astype(dt), inside, C, D)
    return (np.ascontiguousarray(vol), count.astype(np.int64)), cache


def lift_backward(dvol: np.ndarray, cache: LiftCache) -> LiftGrads:
    """dvol (C + 1, N) -> LiftGrads(dfeatures (V, C, Hf, Wf), ddepth_probs (V, D, Hf, Wf))."""
    V, N = cache.w.shape
    C, D = cache.C, cache.D
    check_array("dvol", dvol, (C + 1, N), finite=False)
    bc = cache.bilinear
    _, _, Hf, Wf = bc.shape
    dvf, dve = dvol[:C].T, dvol[C]                           # (N, C), (N,)
    df = (cache.a * cache.w)[..., None] * dvf[None]          # (V, N, C)
    dw = cache.a * (np.einsum("vnc,nc->vn", cache.f, dvf) + dve[None, :])
    dwq = (D * dw * cache.inside).reshape(-1, 1)
    cw = _corner_weights(bc)
    # scatter-add onto (pixel, bin): one bincount over the flat index pixel * D + bin
    bf = cache.b.reshape(-1, 1)
    tf = cache.t.reshape(-1, 1)
    idx = np.concatenate([(bc.corners * D + bf).ravel(), (bc.corners * D + bf + 1).ravel()])
    val = np.concatenate([(cw * (1 - tf) * dwq).ravel(), (cw * tf * dwq).ravel()])
    dq_flat = np.bincount(idx, weights=val, minlength=V * Hf * Wf * D).astype(df.dtype)
    ddepth = np.ascontiguousarray(dq_flat.reshape(V, Hf, Wf, D).transpose(0, 3, 1, 2))
    # dF = A^T df with A the bilinear interpolation matrix (rwref.nn.bilinear's own
    # form). Written out here because the coordinates need no gradient: the shared
    # backward would also compute d/dcoords (two more sparse products).
    B, Cf = V, C
    A = scipy.sparse.csr_matrix((cw.reshape(-1), bc.corners.reshape(-1),
                                 np.arange(0, 4 * V * N + 1, 4)), shape=(V * N, B * Hf * Wf))
    dF = np.asarray(A.T @ df.reshape(V * N, Cf)).astype(df.dtype)
    dfeat = np.ascontiguousarray(dF.reshape(B, Hf, Wf, Cf).transpose(0, 3, 1, 2))
    return LiftGrads(dfeat, ddepth)
