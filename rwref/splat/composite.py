"""Alpha compositing of projected Gaussians, Eq. 4-5: the readable NumPy reference.

This is the file to study. ``fast/composite_numba.py`` implements the same contract
(the same signature, cache and results to rounding) as a parallel kernel.

Forward (per pixel p with centre x_p = (i + 0.5, j + 0.5), DESIGN.md §4)
------------------------------------------------------------------------
The Gaussians of p's tile (see ``tiles.py``) are visited front to back. For
Gaussian i with 2D mean mu_i, conic Q_i = [[a, b], [b, c]] (the inverse of the
projected covariance, Eq. 3) and opacity o_i:

    d_i     = x_p - mu_i
    sigma_i = 1/2 d_i^T Q_i d_i = 1/2 (a dx^2 + c dy^2) + b dx dy
    G_i     = exp(-sigma_i)                                   (Eq. 1 in 2D)
    alpha_i = min(0.999, o_i G_i)

Gaussian i is *skipped* (it does not touch the pixel) if sigma_i < 0 or
alpha_i < 1/255. With T_i = prod_{j<i} (1 - alpha_j) over the non-skipped j,
the loop *stops before* the first Gaussian whose T_i (1 - alpha_i) would be
<= 1e-4; that Gaussian is not added. The outputs are

    S_p     = sum_i s_i alpha_i T_i + T_final bg      (Eq. 5, C channels)
    D_p     = sum_i d_i alpha_i T_i                   (Eq. 4, d_i = camera z; not normalised)
    A_p     = 1 - T_final                             (accumulated alpha)

Backward (derivation: docs/derivations/compositing.md)
-----------------------------------------------------
With the cotangents (dS_p, dD_p, dA_p) write g_i = dS_p . s_i + dD_p d_i.
Going back to front from T_final (stored) we recover T_i = T_{i+1} / (1 - alpha_i)
and keep the running sum B_i of everything behind i,

    B_i = sum_{j>i} g_j alpha_j T_j + (dS_p . bg - dA_p) T_final,

so that

    dL/ds_i     += dS_p alpha_i T_i          dL/dd_i += dD_p alpha_i T_i
    dL/dalpha_i  = g_i T_i - B_i / (1 - alpha_i)
    dL/do_i     += dL/dalpha_i G_i                     (0 where clamped)
    dL/dsigma_i  = -dL/dalpha_i o_i G_i                (0 where clamped)
    dL/dmu_i    += dL/dsigma_i * (-(a dx + b dy), -(b dx + c dy))
    dL/dQ_i     += dL/dsigma_i * (dx^2 / 2, dx dy, dy^2 / 2)     as [a, b, c]

Non-differentiable points (tests keep a margin from them):
  * the alpha clamp o G = 0.999 (above it alpha is constant: zero gradient);
  * the skip threshold o G = 1/255 (alpha jumps from 0 to 1/255);
  * the early stop T (1 - alpha) = 1e-4 (a Gaussian and all behind it drop out);
  * the tile cut: mu +- radius crossing a multiple of 16 px (tile binning), and
    any change of the depth order (depths crossing);
  * sigma = 0 for a conic that is not positive definite (the sigma < 0 skip).

Precision: all arithmetic is in the inputs' dtype (float32 or float64), G =
exp(-sigma) included. G comes from ``fast/exp_neg.py``'s :func:`exp_neg`, not
``np.exp``: the Numba kernel evaluates the same operations, so both backends get
bitwise the same G and take the same discrete decisions (skip, stop).

Shapes: means2d (N, 2), conics (N, 3), opacities (N,), colors (N, C),
depths (N,), radii (N, 2) int, background (C,) -> image (H, W, C),
depth (H, W), alpha (H, W).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array, check_in_range, check_shape
from .fast.exp_neg import SIGMA_CLIP, exp_neg
from .tiles import TILE_SIZE, TileBins, bin_gaussians

__all__ = ["ALPHA_MAX", "ALPHA_MIN", "T_MIN", "CompositeOutputs", "CompositeGrads",
           "CompositeCache", "check_composite_inputs", "working_arrays", "binned_radii",
           "prepare_composite", "composite_forward", "composite_backward",
           "check_composite_cotangents"]

ALPHA_MAX = 0.999        # alpha clamp (keeps 1 - alpha >= 1e-3 for the backward division)
ALPHA_MIN = 1.0 / 255.0  # skip Gaussians that would change an 8-bit pixel by less than 1
T_MIN = 1e-4             # stop before the transmittance would fall to this


class CompositeOutputs(NamedTuple):
    image: np.ndarray    # (H, W, C)  S of Eq. 5 plus T_final * background
    depth: np.ndarray    # (H, W)     D of Eq. 4 (background depth 0)
    alpha: np.ndarray    # (H, W)     1 - T_final


class CompositeGrads(NamedTuple):
    dmeans2d: np.ndarray   # (N, 2)
    dconics: np.ndarray    # (N, 3)
    dopacities: np.ndarray  # (N,)
    dcolors: np.ndarray    # (N, C)
    ddepths: np.ndarray    # (N,)


class CompositeCache(NamedTuple):
    means2d: np.ndarray
    conics: np.ndarray
    opacities: np.ndarray
    colors: np.ndarray
    depths: np.ndarray
    background: np.ndarray
    bins: TileBins
    T_final: np.ndarray     # (H, W) transmittance after the last added Gaussian
    last_count: np.ndarray  # (H, W) int32: tile-list position + 1 of the last added Gaussian
    n_visited: np.ndarray   # (H, W) int32: tile-list entries evaluated (Gaussian-pixel pairs)
    width: int
    height: int


class _Consts(NamedTuple):
    """The thresholds in the working dtype, so float32 runs compare in float32."""
    half: np.floating
    one: np.floating
    alpha_max: np.floating
    alpha_min: np.floating
    t_min: np.floating


def _consts(dtype) -> _Consts:
    t = np.dtype(dtype).type
    return _Consts(t(0.5), t(1.0), t(ALPHA_MAX), t(ALPHA_MIN), t(T_MIN))


def check_composite_inputs(means2d, conics, opacities, colors, depths, radii,
                           background) -> None:
    """The entry checks: shapes, float dtypes, finite values, opacities in [0, 1] and an
    integer radii array. A ValueError (TypeError for a dtype) names the array and the
    first bad index."""
    dims = check_array("means2d", means2d, ("N", 2))
    check_array("conics", conics, ("N", 3), dims)
    check_array("opacities", opacities, ("N",), dims)
    check_in_range("opacities", opacities, 0.0, 1.0)
    check_array("colors", colors, ("N", "C"), dims)
    check_array("depths", depths, ("N",), dims)
    check_shape("radii", radii, ("N", 2), dims)
    if radii.dtype.kind not in "iu":
        raise TypeError(f"radii: expected an integer array, got {radii.dtype}")
    check_array("background", np.asarray(background), ("C",), dims)


def working_arrays(means2d, conics, opacities, colors, depths, background) -> tuple:
    """The inputs, C-contiguous, in one float dtype: the result type of the first five."""
    dtype = np.result_type(means2d, conics, opacities, colors, depths)
    return tuple(np.ascontiguousarray(a, dtype=dtype)
                 for a in (means2d, conics, opacities, colors, depths, background))


def binned_radii(opacities, radii):
    """The radii to bin with: 0 (not binned) for a Gaussian with opacity < 1/255. It can
    never pass the alpha test (alpha <= o), so leaving it out changes no output or
    gradient. ``opacities`` in the working dtype."""
    live = opacities >= _consts(opacities.dtype).alpha_min
    return np.where(live[:, None], radii, 0)


def prepare_composite(means2d, conics, opacities, colors, depths, radii, width, height,
                      background, tile_size=TILE_SIZE):
    """Entry checks and tile binning (``tiles.bin_gaussians``) -> ``(arrays, bins)``,
    ``arrays`` = (means2d, conics, opacities, colors, depths, background) in one float
    dtype (:func:`working_arrays`)."""
    check_composite_inputs(means2d, conics, opacities, colors, depths, radii, background)
    arrays = working_arrays(means2d, conics, opacities, colors, depths, background)
    bins = bin_gaussians(arrays[0], binned_radii(arrays[2], radii), arrays[4], width, height,
                         tile_size)
    return arrays, bins


def check_composite_cotangents(dimage, ddepth, dalpha, cache: CompositeCache,
                               finite: bool = True):
    """Shape-check the cotangents (and that they are finite, unless ``finite`` is False)
    and cast them to the forward's dtype."""
    h, w, c = cache.height, cache.width, cache.colors.shape[1]
    check_array("dimage", dimage, (h, w, c), finite=finite)
    check_array("ddepth", ddepth, (h, w), finite=finite)
    check_array("dalpha", dalpha, (h, w), finite=finite)
    dt = cache.means2d.dtype
    return (np.ascontiguousarray(dimage, dt), np.ascontiguousarray(ddepth, dt),
            np.ascontiguousarray(dalpha, dt))


def _tile_pixels(bins: TileBins, t: int, width: int, height: int, dtype):
    """Pixel index ranges of tile t and the flattened pixel centres (P,) of its pixels."""
    ty, tx = divmod(t, bins.tiles_x)
    x0, y0 = tx * bins.tile_size, ty * bins.tile_size
    x1, y1 = min(x0 + bins.tile_size, width), min(y0 + bins.tile_size, height)
    px, py = np.meshgrid(np.arange(x0, x1) + 0.5, np.arange(y0, y1) + 0.5)
    return (slice(y0, y1), slice(x0, x1)), px.ravel().astype(dtype), py.ravel().astype(dtype)


def _alpha(px, py, mean, conic, opacity, k: _Consts):
    """sigma, G, o*G and alpha of one Gaussian at the pixel centres (px, py)."""
    dx = px - mean[0]
    dy = py - mean[1]
    a, b, c = conic
    sigma = k.half * (a * dx * dx + c * dy * dy) + b * dx * dy
    # G = exp(-sigma) in the dtype (see exp_neg). Clipping to [0, 6] changes nothing:
    # sigma < 0 is skipped, and for sigma > 6 alpha < 1/255.
    G = exp_neg(np.clip(sigma, 0.0, SIGMA_CLIP), px.dtype)
    raw = opacity * G
    alpha = np.minimum(raw, k.alpha_max)
    return dx, dy, sigma, G, raw, alpha


def composite_forward(means2d, conics, opacities, colors, depths, radii, width: int, height: int,
                      background, tile_size: int = TILE_SIZE):
    """Eq. 4-5 front to back, per tile, vectorised over the tile's pixels.

    Returns ``(CompositeOutputs(image (H,W,C), depth (H,W), alpha (H,W)), CompositeCache)``.
    """
    (means2d, conics, opacities, colors, depths, background), bins = prepare_composite(
        means2d, conics, opacities, colors, depths, radii, width, height, background, tile_size)
    dt = means2d.dtype
    k = _consts(dt)
    C = colors.shape[1]
    image = np.zeros((height, width, C), dt)
    depth = np.zeros((height, width), dt)
    T_final = np.ones((height, width), dt)
    last_count = np.zeros((height, width), np.int32)
    n_visited = np.zeros((height, width), np.int32)

    for t in range(bins.num_tiles):
        block, px, py = _tile_pixels(bins, t, width, height, dt)
        P = px.size
        T = np.ones(P, dt)
        S = np.zeros((P, C), dt)
        D = np.zeros(P, dt)
        done = np.zeros(P, bool)
        last = np.zeros(P, np.int32)
        visited = np.zeros(P, np.int32)
        for pos, g in enumerate(bins.tile_ids(t)):
            if done.all():
                break
            visited[~done] = pos + 1
            _, _, sigma, _, _, alpha = _alpha(px, py, means2d[g], conics[g], opacities[g], k)
            use = ~done & (sigma >= 0) & (alpha >= k.alpha_min)
            next_T = T * (k.one - alpha)
            stop = use & (next_T <= k.t_min)     # stop *before* this Gaussian
            done |= stop
            use &= ~stop
            vis = np.where(use, alpha * T, 0)    # alpha_i T_i, the weight in Eq. 4-5
            for ch in range(C):
                S[:, ch] += vis * colors[g, ch]
            D += vis * depths[g]
            T = np.where(use, next_T, T)
            last[use] = pos + 1
        image[block] = (S + T[:, None] * background).reshape(image[block].shape)
        depth[block] = D.reshape(depth[block].shape)
        T_final[block] = T.reshape(T_final[block].shape)
        last_count[block] = last.reshape(last_count[block].shape)
        n_visited[block] = visited.reshape(n_visited[block].shape)

    out = CompositeOutputs(image, depth, (k.one - T_final).astype(dt))
    cache = CompositeCache(means2d, conics, opacities, colors, depths, background, bins,
                           T_final, last_count, n_visited, int(width), int(height))
    return out, cache


def composite_backward(dimage, ddepth, dalpha, cache: CompositeCache, *,
                       check_finite: bool = True) -> CompositeGrads:
    """Back to front from T_final (3DGS style). dimage (H,W,C), ddepth (H,W), dalpha (H,W).
    ``check_finite=False`` skips the finiteness check of the cotangents (their shapes are
    always checked): for callers that have checked them already, as render_backward."""
    dimage, ddepth, dalpha = check_composite_cotangents(dimage, ddepth, dalpha, cache,
                                                        check_finite)
    means2d, conics, opacities, colors, depths = (cache.means2d, cache.conics, cache.opacities,
                                                  cache.colors, cache.depths)
    bins, dt = cache.bins, means2d.dtype
    k = _consts(dt)
    N, C = colors.shape
    dmeans2d = np.zeros((N, 2), dt)
    dconics = np.zeros((N, 3), dt)
    dopacities = np.zeros(N, dt)
    dcolors = np.zeros((N, C), dt)
    ddepths = np.zeros(N, dt)

    for t in range(bins.num_tiles):
        block, px, py = _tile_pixels(bins, t, cache.width, cache.height, dt)
        n_last = cache.last_count[block].ravel()
        if n_last.size == 0 or n_last.max() == 0:
            continue
        ids = bins.tile_ids(t)
        T = cache.T_final[block].ravel().copy()
        dS = dimage[block].reshape(-1, C)
        dD = ddepth[block].ravel()
        dA = dalpha[block].ravel()
        # B: the loss of everything behind the current Gaussian, starting with the background.
        dot_bg = np.zeros_like(T)
        for ch in range(C):
            dot_bg = dot_bg + dS[:, ch] * cache.background[ch]
        B = (dot_bg - dA) * T
        for pos in range(int(n_last.max()) - 1, -1, -1):
            g = ids[pos]
            dx, dy, sigma, G, raw, alpha = _alpha(px, py, means2d[g], conics[g], opacities[g], k)
            use = (pos < n_last) & (sigma >= 0) & (alpha >= k.alpha_min)
            if not use.any():
                continue
            one_minus = k.one - alpha
            T_before = T / one_minus                  # T_i from T_{i+1}
            vis = alpha * T_before
            gval = dD * depths[g]                     # g_i = dS . s_i + dD d_i
            for ch in range(C):
                gval = gval + dS[:, ch] * colors[g, ch]
            dal = gval * T_before - B / one_minus     # dL/dalpha_i
            B = np.where(use, B + gval * vis, B)
            T = np.where(use, T_before, T)

            vis_u = np.where(use, vis, 0)
            dcolors[g] += (dS * vis_u[:, None]).sum(axis=0)
            ddepths[g] += (dD * vis_u).sum()
            draw = np.where(use & (raw <= k.alpha_max), dal, 0)   # the clamp kills the gradient
            dopacities[g] += (draw * G).sum()
            dsig = -draw * raw                        # d(o G)/dsigma = -o G
            dconics[g, 0] += (dsig * k.half * dx * dx).sum()
            dconics[g, 1] += (dsig * dx * dy).sum()
            dconics[g, 2] += (dsig * k.half * dy * dy).sum()
            dmeans2d[g, 0] += (-dsig * (conics[g, 0] * dx + conics[g, 1] * dy)).sum()
            dmeans2d[g, 1] += (-dsig * (conics[g, 1] * dx + conics[g, 2] * dy)).sum()
    return CompositeGrads(dmeans2d, dconics, dopacities, dcolors, ddepths)
