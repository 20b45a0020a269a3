"""A minimal NeRF-style volume renderer over the same voxels, the baseline of Table 5.

The paper's efficiency claim (Table 5, and "we reduce GPU memory usage by at
least half compared to NeRF-based approaches") contrasts splatting one Gaussian
per voxel with ray marching through the voxel grid, as RenderOcc and OccNeRF do.
This module is that ray marcher, written plainly so ``rwref bench img2occ`` can
measure both renderers on the same image, the same rays and the same voxels.

For every pixel centre (u, v) = (j + 0.5, i + 0.5) of camera v, the ray from the
camera centre c along r = R^T K^-1 [u, v, 1] (ego frame, unit camera z) is sampled
at S depths z_k = near + (k + 0.5) (far - near) / S (camera z; the stratified
midpoints, no jitter), at points p_k = c + z_k r, delta = (far - near) / S:

    q_k      = trilinear(volume, p_k)                 (8 voxel corners; 0 outside the grid)
    sigma_k  = q_k^dens                               density per metre (see below)
    alpha_k  = 1 - exp(-sigma_k delta |r|)
    T_k      = prod_{j<k} (1 - alpha_j),   w_k = T_k alpha_k
    S        = sum_k w_k s_k + T_S bg                 (s_k = trilinear semantic probabilities)
    D        = sum_k w_k z_k                          (camera z, as Eq. 4)

The voxel quantities are those of the Gaussians: with the voxel opacity
o = sigmoid(density_logit), the density is sigma = -log(1 - o) / voxel_size, so a
ray crossing one voxel of constant density has alpha = o, the Gaussian's peak
opacity. (The bench interpolates sigma, the NeRF quantity, not o.)

Backward (the same recursion as the splatting compositor, docs/derivations/img2occ.md):
g_k = dS . s_k + dD z_k, B_k = sum_{j>k} g_j w_j + (dS . bg) T_S,

    dalpha_k = g_k T_k - B_k / (1 - alpha_k),   dsigma_k = dalpha_k (1 - alpha_k) delta |r|
    ds_k = dS w_k,   then the transpose of the trilinear lookup scatters both onto the voxels.

The lookup is a sparse matrix A (rays * S, X * Y * Z) with 8 weights per row, so
samples = A vol and dvol = A^T dsamples. What it must keep for the backward
(A, and S x C samples per ray) is the memory a NeRF-style renderer pays: it
grows with rays x samples, while splatting keeps one entry per Gaussian-tile pair.

Non-differentiable points: the trilinear cell boundaries (in the coordinates,
which are constants here) and none in the voxel values.

Shapes: sigma (X, Y, Z) >= 0, sem (C, X, Y, Z), viewmat (4, 4), K (3, 3) ->
semantic (H, W, C), depth (H, W).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse

from ...config import GridConfig
from ...core.checks import check_array

__all__ = ["RayMarchCache", "raymarch_forward", "raymarch_backward", "density_from_logit",
           "trilinear_matrix"]


def density_from_logit(density_logit: np.ndarray, voxel_size: float) -> np.ndarray:
    """sigma = -log(1 - sigmoid(l)) / voxel = softplus(l) / voxel (per metre)."""
    return np.logaddexp(0.0, density_logit) / voxel_size


def trilinear_matrix(points: np.ndarray, grid: GridConfig):
    """CSR (P, X*Y*Z): row p holds the 8 trilinear weights of point p (0 outside the grid).

    Voxel values sit at the centres min + (i + 0.5) size; a point outside the box
    spanned by the outermost centres reads 0 (the renderer treats it as empty).
    """
    X, Y, Z = grid.shape
    lo = np.asarray(grid.range_min, np.float64)
    t = (points - lo) / grid.voxel_size - 0.5                    # index space
    size = np.array([X, Y, Z])
    valid = np.all((t >= 0) & (t <= size - 1), axis=1)
    t = np.where(valid[:, None], t, 0.0)
    i0 = np.clip(np.floor(t), 0, np.maximum(size - 2, 0)).astype(np.int64)
    f = t - i0
    i1 = np.minimum(i0 + 1, size - 1)
    rows = []
    weights = []
    for cx in (0, 1):
        for cy in (0, 1):
            for cz in (0, 1):
                ix = i1[:, 0] if cx else i0[:, 0]
                iy = i1[:, 1] if cy else i0[:, 1]
                iz = i1[:, 2] if cz else i0[:, 2]
                w = ((f[:, 0] if cx else 1 - f[:, 0]) * (f[:, 1] if cy else 1 - f[:, 1])
                     * (f[:, 2] if cz else 1 - f[:, 2]))
                rows.append((ix * Y + iy) * Z + iz)
                weights.append(w * valid)
    cols = np.stack(rows, axis=1)
    data = np.stack(weights, axis=1)
    P = points.shape[0]
    indptr = np.arange(0, 8 * P + 1, 8)
    return scipy.sparse.csr_matrix((data.reshape(-1), cols.reshape(-1), indptr),
                                   shape=(P, X * Y * Z))


class RayMarchCache(NamedTuple):
    A: object                 # CSR (R*S, N) trilinear lookup
    sem_s: np.ndarray         # (R, S, C) sampled semantics
    alpha: np.ndarray         # (R, S)
    T: np.ndarray             # (R, S) transmittance before each sample
    z: np.ndarray             # (S,) camera depths of the samples
    step: np.ndarray          # (R,) delta |r| per ray
    background: np.ndarray    # (C,)
    shape: tuple              # (C, X, Y, Z)
    hw: tuple


def _rays(viewmat, K, H, W):
    """Origins (3,) and unit-z directions (H*W, 3) in the world frame."""
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    d_cam = np.stack([(jj - K[0, 2]) / K[0, 0], (ii - K[1, 2]) / K[1, 1], np.ones_like(jj)],
                     axis=-1).reshape(-1, 3)
    R, t = viewmat[:3, :3], viewmat[:3, 3]
    origin = -R.T @ t
    return origin, d_cam @ R                                   # rows: R^T d_cam


def raymarch_forward(sigma, sem, grid: GridConfig, viewmat, K, width: int, height: int,
                     background, n_samples: int = 96, near: float = 1.0, far: float = 60.0):
    """Volume-render one camera. Returns ((semantic (H, W, C), depth (H, W)), RayMarchCache)."""
    dims = check_array("sem", sem, ("C",) + tuple(grid.shape))
    check_array("sigma", sigma, tuple(grid.shape))
    check_array("viewmat", viewmat, (4, 4))
    check_array("K", K, (3, 3))
    background = np.asarray(background)
    check_array("background", background, (dims["C"],))
    if n_samples < 1 or not 0 < near < far:
        raise ValueError(f"need n_samples >= 1 and 0 < near < far, got {n_samples}, {near}, {far}")
    C = dims["C"]
    dt = sem.dtype
    origin, dirs = _rays(np.asarray(viewmat, np.float64), np.asarray(K, np.float64), height, width)
    R = dirs.shape[0]
    delta = (far - near) / n_samples
    z = near + (np.arange(n_samples) + 0.5) * delta
    pts = origin[None, None, :] + z[None, :, None] * dirs[:, None, :]          # (R, S, 3)
    A = trilinear_matrix(pts.reshape(-1, 3), grid).astype(dt)
    N = sigma.size
    sig_s = np.asarray(A @ sigma.reshape(N)).reshape(R, n_samples)
    sem_s = np.asarray(A @ sem.reshape(C, N).T).reshape(R, n_samples, C)
    step = (delta * np.linalg.norm(dirs, axis=1)).astype(dt)
    alpha = 1.0 - np.exp(-sig_s * step[:, None])
    T = np.cumprod(np.concatenate([np.ones((R, 1), dt), 1.0 - alpha[:, :-1]], axis=1), axis=1)
    w = T * alpha
    T_end = T[:, -1] * (1.0 - alpha[:, -1])
    image = np.einsum("rs,rsc->rc", w, sem_s) + T_end[:, None] * background[None, :]
    depth = w @ z.astype(dt)
    cache = RayMarchCache(A, sem_s, alpha, T, z.astype(dt), step, background.astype(dt),
                          (C,) + tuple(grid.shape), (height, width))
    return (image.reshape(height, width, C), depth.reshape(height, width)), cache


def raymarch_backward(dsemantic, ddepth, cache: RayMarchCache):
    """(dsemantic (H, W, C), ddepth (H, W)) -> (dsigma (X, Y, Z), dsem (C, X, Y, Z))."""
    H, W = cache.hw
    C = cache.shape[0]
    check_array("dsemantic", dsemantic, (H, W, C), finite=False)
    check_array("ddepth", ddepth, (H, W), finite=False)
    dS = dsemantic.reshape(-1, C)
    dD = ddepth.reshape(-1)
    alpha, T = cache.alpha, cache.T
    w = T * alpha
    T_end = T[:, -1] * (1.0 - alpha[:, -1])
    g = np.einsum("rc,rsc->rs", dS, cache.sem_s) + dD[:, None] * cache.z[None, :]
    # B_k: everything behind sample k (later samples and the background)
    gw = g * w
    behind = np.cumsum(gw[:, ::-1], axis=1)[:, ::-1] - gw
    B = behind + (dS @ cache.background)[:, None] * T_end[:, None]
    dalpha = g * T - B / (1.0 - alpha)
    dsig_s = dalpha * (1.0 - alpha) * cache.step[:, None]
    dsem_s = w[:, :, None] * dS[:, None, :]
    N = int(np.prod(cache.shape[1:]))
    At = cache.A.T.tocsr()
    dsigma = np.asarray(At @ dsig_s.reshape(-1)).reshape(cache.shape[1:])
    dsem = np.asarray(At @ dsem_s.reshape(-1, C)).T.reshape(cache.shape)
    assert dsem.size == C * N
    return dsigma, dsem
