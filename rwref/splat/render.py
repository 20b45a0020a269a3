"""render(): splat a set of 3D Gaussians into a rig of V cameras (Eq. 1-5 chained).

Per camera v (DESIGN.md §4 "Splatting"):

    Eq. 2-3   (means2d, conics, depths, radii) = project_forward(means, quats, scales,
                                                                 viewmats[v], Ks[v])
    tiles     bin the projected Gaussians into 16 x 16 tiles, sorted by camera z
    Eq. 4-5   (semantic[v], depth[v], alpha[v]) = composite_forward(means2d, conics,
                                                     opacities[v], colors[v], depths, ...)

The rendered depth (Eq. 4) uses d_i = camera z, the projection's ``depths``,
so the depth channel's gradient reaches the means through ``project_backward``.

Backward, per camera and then summed over cameras (a Gaussian seen by several
cameras collects a gradient from each):

    (dmeans2d, dconics, dopacities, dcolors, ddepths) = composite_backward(...)
    (dmeans, dquats, dscales) += project_backward((dmeans2d, dconics, ddepths))

Opacities may be shared (N,) or per camera (V, N), colors (N, C) or (V, N, C)
(Img2Occ predicts per-camera attributes); each gradient comes back in the shape
of its input. Culled Gaussians (behind the camera, off the image) get zero
gradient from that camera. The non-differentiable points are those of the
projection (near/far planes, the off-image cut, the Jacobian clamp, the radius
ceil) and of the compositor (the alpha clamp, the 1/255 skip, the early stop,
the tile cut and depth order; see ``composite_numpy``).

Shapes: means (N, 3), quats (N, 4) (w, x, y, z), scales (N, 3), opacities (N,)
or (V, N), colors (N, C) or (V, N, C), viewmats (V, 4, 4) world->camera
(OpenCV), Ks (V, 3, 3), background (C,) -> semantic (V, H, W, C),
depth (V, H, W), alpha (V, H, W).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..nn.checks import check_array
from . import composite_numba, composite_numpy
from .projection import ProjectedCotangents, project_backward, project_forward
from .validate import validate_gaussians

__all__ = ["BACKENDS", "RenderOutputs", "RenderGrads", "RenderCache", "render", "render_backward"]

BACKENDS = {"numpy": composite_numpy, "numba": composite_numba}


class RenderOutputs(NamedTuple):
    semantic: np.ndarray   # (V, H, W, C)
    depth: np.ndarray      # (V, H, W)
    alpha: np.ndarray      # (V, H, W)


class RenderGrads(NamedTuple):
    dmeans: np.ndarray      # (N, 3)
    dquats: np.ndarray      # (N, 4)
    dscales: np.ndarray     # (N, 3)
    dopacities: np.ndarray  # (N,) or (V, N), like the input
    dcolors: np.ndarray     # (N, C) or (V, N, C), like the input


class RenderCache(NamedTuple):
    projection: tuple        # V ProjectionCache
    composite: tuple         # V CompositeCache
    backend: str
    opacities_shape: tuple
    colors_shape: tuple
    dtypes: tuple            # dtypes of (means, quats, scales, opacities, colors)


def _per_camera(name, arr, n_views, rank_shared):
    """(shared?, list of V per-camera views) for an (..) or (V, ..) attribute."""
    if not isinstance(arr, np.ndarray):
        raise TypeError(f"{name}: expected a numpy array, got {type(arr).__name__}")
    if arr.ndim == rank_shared:
        return [arr] * n_views
    if arr.ndim == rank_shared + 1:
        if arr.shape[0] != n_views:
            raise ValueError(f"{name}: per-camera shape {arr.shape} needs V={n_views} on axis 0")
        return [arr[v] for v in range(n_views)]
    raise ValueError(f"{name}: expected {rank_shared} dims (shared) or {rank_shared + 1} "
                     f"(per camera, V first), got shape {arr.shape}")


def render(means, quats, scales, opacities, colors, viewmats, Ks, width: int, height: int,
           background, backend: str = "numba", near: float = 0.01, far: float = 1e10):
    """Render V cameras. Returns ``(RenderOutputs, RenderCache)``; see the module docstring."""
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {sorted(BACKENDS)}, got {backend!r}")
    dims = check_array("viewmats", viewmats, ("V", 4, 4))
    check_array("Ks", Ks, ("V", 3, 3), dims)
    V = dims["V"]
    if V == 0:
        raise ValueError("viewmats: expected at least one camera, got V=0")
    opac_v = _per_camera("opacities", opacities, V, 1)
    colors_v = _per_camera("colors", colors, V, 2)
    per_camera = opacities.ndim == 2 or colors.ndim == 3
    for v in range(V if per_camera else min(V, 1)):      # every camera's attributes
        validate_gaussians(means, quats, scales, opac_v[v], colors_v[v])
    C = colors.shape[-1]
    check_array("background", np.asarray(background), (C,))
    dtype = np.result_type(means, quats, scales, opacities, colors)
    comp = BACKENDS[backend]

    semantic = np.empty((V, height, width, C), dtype)
    depth = np.empty((V, height, width), dtype)
    alpha = np.empty((V, height, width), dtype)
    proj_caches, comp_caches = [], []
    for v in range(V):
        proj, pcache = project_forward(means, quats, scales, viewmats[v], Ks[v], width, height,
                                       near=near, far=far)
        out, ccache = comp.composite_forward(
            proj.means2d.astype(dtype), proj.conics.astype(dtype), opac_v[v], colors_v[v],
            proj.depths.astype(dtype), proj.radii, width, height, background)
        semantic[v], depth[v], alpha[v] = out.image, out.depth, out.alpha
        proj_caches.append(pcache)
        comp_caches.append(ccache)
    cache = RenderCache(tuple(proj_caches), tuple(comp_caches), backend, opacities.shape,
                        colors.shape, tuple(a.dtype for a in (means, quats, scales, opacities,
                                                              colors)))
    return RenderOutputs(semantic, depth, alpha), cache


def render_backward(dsemantic, ddepth, dalpha, cache: RenderCache) -> RenderGrads:
    """dsemantic (V, H, W, C), ddepth (V, H, W), dalpha (V, H, W) -> RenderGrads."""
    V = len(cache.composite)
    n = cache.opacities_shape[-1]
    C = cache.colors_shape[-1]
    if V:
        h, w = cache.composite[0].height, cache.composite[0].width
        check_array("dsemantic", dsemantic, (V, h, w, C))
        check_array("ddepth", ddepth, (V, h, w))
        check_array("dalpha", dalpha, (V, h, w))
    comp = BACKENDS[cache.backend]
    dmeans = np.zeros((n, 3))
    dquats = np.zeros((n, 4))
    dscales = np.zeros((n, 3))
    dopac = np.zeros((V, n))
    dcolors = np.zeros((V, n, C))
    for v in range(V):
        g = comp.composite_backward(dsemantic[v], ddepth[v], dalpha[v], cache.composite[v])
        pg = project_backward(ProjectedCotangents(dmeans2d=g.dmeans2d, dconics=g.dconics,
                                                  ddepths=g.ddepths), cache.projection[v])
        dmeans += pg.dmeans
        dquats += pg.dquats
        dscales += pg.dscales
        dopac[v] = g.dopacities
        dcolors[v] = g.dcolors
    if len(cache.opacities_shape) == 1:
        dopac = dopac.sum(axis=0)
    if len(cache.colors_shape) == 2:
        dcolors = dcolors.sum(axis=0)
    dts = cache.dtypes
    return RenderGrads(dmeans.astype(dts[0]), dquats.astype(dts[1]), dscales.astype(dts[2]),
                       dopac.astype(dts[3]), dcolors.astype(dts[4]))
