"""Alpha compositing of projected Gaussians, Eq. 4-5: the readable NumPy reference.

This is the file to study. ``composite_numba.py`` implements the same contract
(same signature, same cache, same results to rounding) as a parallel kernel.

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
exp(-sigma) included: :func:`exp_neg` evaluates it with plain + and * (to 1 ulp in
float64, 1.25 ulp in float32), with the same operations in both backends. So both
backends get bitwise the same G and take the same discrete decisions (skip, stop).

Shapes: means2d (N, 2), conics (N, 3), opacities (N,), colors (N, C),
depths (N,), radii (N, 2) int, background (C,) -> image (H, W, C),
depth (H, W), alpha (H, W).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..nn.checks import check_array, check_in_range, check_shape
from .tiles import TILE_SIZE, TileBins, bin_gaussians

__all__ = ["ALPHA_MAX", "ALPHA_MIN", "T_MIN", "SIGMA_CLIP", "EXP_COEFS", "EXP32_COEFS",
           "exp_neg", "CompositeOutputs", "CompositeGrads",
           "CompositeCache", "prepare_composite", "composite_forward", "composite_backward",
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
    pairs: tuple | None = None   # composite_numba's PairList (the composited pairs); the
                                 # reference records none, its backward needs none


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


def prepare_composite(means2d, conics, opacities, colors, depths, radii, width, height,
                      background, tile_size=TILE_SIZE, binner=bin_gaussians,
                      check_attributes=True):
    """Shared entry checks and tile binning of both backends.

    ``binner`` bins the Gaussians: ``tiles.bin_gaussians`` (NumPy, the reference)
    or its Numba twin ``tiles_numba.bin_gaussians_numba``; the bins are identical.

    Returns ``(arrays, bins)`` where ``arrays`` = (means2d, conics, opacities,
    colors, depths, background) all in one float dtype (the result type of the
    inputs). Gaussians with opacity < 1/255 can never pass the alpha test
    (alpha <= o), so they are not binned; this changes no output or gradient.
    ``check_attributes=False`` skips the value checks of opacities (finite, in [0, 1])
    and colors (finite), for a caller that has checked them (render: the whole scene
    once, not every camera's rows again); shapes are always checked, and the projected
    means2d, conics and depths always for finite values.
    """
    dims = check_array("means2d", means2d, ("N", 2))
    check_array("conics", conics, ("N", 3), dims)
    check_array("opacities", opacities, ("N",), dims, finite=check_attributes)
    if check_attributes:
        check_in_range("opacities", opacities, 0.0, 1.0)
    check_array("colors", colors, ("N", "C"), dims, finite=check_attributes)
    check_array("depths", depths, ("N",), dims)
    check_shape("radii", radii, ("N", 2), dims)
    if radii.dtype.kind not in "iu":
        raise TypeError(f"radii: expected an integer array, got {radii.dtype}")
    background = np.asarray(background)
    check_array("background", background, ("C",), dims)
    dtype = np.result_type(means2d, conics, opacities, colors, depths)
    arrays = tuple(np.ascontiguousarray(a, dtype=dtype)
                   for a in (means2d, conics, opacities, colors, depths, background))
    live = opacities.astype(dtype) >= _consts(dtype).alpha_min
    radii_live = np.where(live[:, None], radii, 0)
    bins = binner(arrays[0], radii_live, arrays[4], width, height, tile_size)
    return arrays, bins


def check_out(out, width: int, height: int, channels: int, dtype):
    """Validate the ``out=`` buffers of composite_forward: a CompositeOutputs of
    C-contiguous arrays, image (H, W, C), depth and alpha (H, W), in the forward's dtype."""
    if not isinstance(out, CompositeOutputs):
        raise TypeError(f"out: expected CompositeOutputs, got {type(out).__name__}")
    for name, arr, shape in (("image", out.image, (height, width, channels)),
                             ("depth", out.depth, (height, width)),
                             ("alpha", out.alpha, (height, width))):
        if not isinstance(arr, np.ndarray) or arr.shape != shape or arr.dtype != dtype:
            got = (arr.shape, arr.dtype) if isinstance(arr, np.ndarray) else type(arr).__name__
            raise ValueError(f"out.{name}: expected a {np.dtype(dtype)} array of shape {shape}, "
                             f"got {got}")
        if not arr.flags.c_contiguous or not arr.flags.writeable:
            raise ValueError(f"out.{name}: expected a writeable C-contiguous array")
    return out


def check_composite_cotangents(dimage, ddepth, dalpha, cache: CompositeCache,
                               finite: bool = True):
    """Shape-check the cotangents (and that they are finite, unless ``finite`` is False:
    render_backward has checked all its cameras' at once) and cast them to the
    forward's dtype."""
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
    float64, to 1.25 ulp in float32 (``tests/splat/test_composite_parity.py``).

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
                      background, tile_size: int = TILE_SIZE, out: CompositeOutputs | None = None,
                      *, check_attributes: bool = True):
    """Eq. 4-5 front to back, per tile, vectorised over the tile's pixels.

    Returns ``(CompositeOutputs(image (H,W,C), depth (H,W), alpha (H,W)), CompositeCache)``.
    With ``out`` (``check_out``) the images are written into its arrays, which are
    returned (render() passes one camera's slices of its (V, H, W, ...) outputs).
    ``check_attributes=False``: opacities and colors were checked by the caller
    (``prepare_composite``).
    """
    (means2d, conics, opacities, colors, depths, background), bins = prepare_composite(
        means2d, conics, opacities, colors, depths, radii, width, height, background, tile_size,
        check_attributes=check_attributes)
    dt = means2d.dtype
    k = _consts(dt)
    C = colors.shape[1]
    if out is not None:                   # a bad buffer is refused before any work
        check_out(out, width, height, C, dt)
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

    alpha = (k.one - T_final).astype(dt)
    if out is not None:
        out.image[...], out.depth[...], out.alpha[...] = image, depth, alpha
    else:
        out = CompositeOutputs(image, depth, alpha)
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
