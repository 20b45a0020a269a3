"""render(): splat a set of 3D Gaussians into a rig of V cameras (Eq. 1-5 chained).

Per camera v (DESIGN.md §4 "Splatting"):

    Eq. 2-3   (means2d, conics, depths, radii) = project_forward(means, quats, scales,
                                                                 viewmats[v], Ks[v])
    tiles     bin the projected Gaussians into 16 x 16 tiles, sorted by camera z
    Eq. 4-5   (semantic[v], depth[v], alpha[v]) = composite_forward(means2d, conics,
                                                     opacities[v], colors[v], depths, ...)

``backend`` picks the twins (:mod:`rwref.splat.backend`): "numpy" runs the readable
references (``projection.py``, ``composite.py``), "numba" their parallel Numba twins in
``fast/``, "auto" Numba unless the JIT is disabled; a ``Backend`` may also be given.
The forward and the backward run the same one: the RenderCache records it.

Before projecting, each camera keeps only a cheap superset of the Gaussians the
projection would not cull (``projection.camera_candidates``): in a ring of six
cameras that is most of the projection's work saved, with the same result.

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
the tile cut and depth order; see ``composite.py``).

Shapes: means (N, 3), quats (N, 4) (w, x, y, z), scales (N, 3), opacities (N,)
or (V, N), colors (N, C) or (V, N, C), viewmats (V, 4, 4) world->camera
(OpenCV), Ks (V, 3, 3), background (C,) -> semantic (V, H, W, C),
depth (V, H, W), alpha (V, H, W).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array, check_finite, check_in_range
from .backend import Backend, resolve_backend
from .composite import CompositeOutputs
from .projection import ProjectedCotangents, camera_candidates
from .validate import validate_gaussians

__all__ = ["RenderOutputs", "RenderGrads", "RenderCache", "camera_candidates", "render",
           "render_backward"]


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
    kept: tuple              # V index arrays: the Gaussians each camera projects (a superset)
    projection: tuple        # V projection caches (of the kept Gaussians): ProjectionCache
                             # or ProjectionNumbaCache, as ``backend`` says
    composite: tuple         # V CompositeCache or CompositeNumbaCache
    backend: Backend         # the functions that ran (backend.NUMPY or backend.NUMBA)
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
           background, backend: str | Backend = "numba", near: float = 0.01,
           far: float = 1e10):
    """Render V cameras. Returns ``(RenderOutputs, RenderCache)``; see the module docstring."""
    be = resolve_backend(backend)
    dims = check_array("viewmats", viewmats, ("V", 4, 4))
    check_array("Ks", Ks, ("V", 3, 3), dims)
    V = dims["V"]
    if V == 0:
        raise ValueError("viewmats: expected at least one camera, got V=0")
    opac_v = _per_camera("opacities", opacities, V, 1)
    colors_v = _per_camera("colors", colors, V, 2)
    validate_gaussians(means, quats, scales, opac_v[0], colors_v[0])
    # Per-camera attributes: every camera's values at once, so that the index of a bad
    # value names its camera. (The Numba backend does not check the cameras' rows again.)
    if opacities.ndim == 2:
        check_finite("opacities", opacities)
        check_in_range("opacities", opacities, 0.0, 1.0)
    if colors.ndim == 3:
        check_finite("colors", colors)
    C = colors.shape[-1]
    check_array("background", np.asarray(background), (C,))
    dtype = np.result_type(means, quats, scales, opacities, colors)
    semantic = np.empty((V, height, width, C), dtype)
    depth = np.empty((V, height, width), dtype)
    alpha = np.empty((V, height, width), dtype)
    # Made contiguous once, not once per camera inside the candidate pass (a column-major
    # means cost a 62k-row copy per camera in the (b) scene of `rwref bench splat`).
    means, quats, scales = (np.ascontiguousarray(a) for a in (means, quats, scales))
    rows = be.take_rows
    kept, proj_caches, comp_caches = [], [], []
    for v in range(V):
        idx = be.camera_candidates(means, scales, viewmats[v], Ks[v], width, height, near, far)
        proj, pcache = be.project_forward(rows(means, idx), rows(quats, idx), rows(scales, idx),
                                          viewmats[v], Ks[v], width, height, near, far)
        ccache = be.composite_into(       # straight into camera v's slices
            CompositeOutputs(semantic[v], depth[v], alpha[v]), proj.means2d.astype(dtype),
            proj.conics.astype(dtype), rows(opac_v[v], idx), rows(colors_v[v], idx),
            proj.depths.astype(dtype), proj.radii, width, height, background)
        kept.append(idx)
        proj_caches.append(pcache)
        comp_caches.append(ccache)
    cache = RenderCache(tuple(kept), tuple(proj_caches), tuple(comp_caches), be,
                        opacities.shape, colors.shape,
                        tuple(a.dtype for a in (means, quats, scales, opacities, colors)))
    return RenderOutputs(semantic, depth, alpha), cache


def _check_finite_cotangents(dsemantic, ddepth, dalpha) -> None:
    """The exact check of all cameras' cotangents, run when a camera's backward found a
    bad value: its ValueError names the index (camera first)."""
    for name, arr in (("dsemantic", dsemantic), ("ddepth", ddepth), ("dalpha", dalpha)):
        check_finite(name, arr)


def render_backward(dsemantic, ddepth, dalpha, cache: RenderCache) -> RenderGrads:
    """dsemantic (V, H, W, C), ddepth (V, H, W), dalpha (V, H, W) -> RenderGrads."""
    V = len(cache.composite)
    n = cache.opacities_shape[-1]
    C = cache.colors_shape[-1]
    if V:        # shapes here; the values inside each camera's compositor backward
        h, w = cache.composite[0].height, cache.composite[0].width
        check_array("dsemantic", dsemantic, (V, h, w, C), finite=False)
        check_array("ddepth", ddepth, (V, h, w), finite=False)
        check_array("dalpha", dalpha, (V, h, w), finite=False)
    be = cache.backend
    dmeans = np.zeros((n, 3))
    dquats = np.zeros((n, 4))
    dscales = np.zeros((n, 3))
    shared_o, shared_c = len(cache.opacities_shape) == 1, len(cache.colors_shape) == 2
    dopac = np.zeros(n if shared_o else (V, n))
    dcolors = np.zeros((n, C) if shared_c else (V, n, C))
    for v in range(V):
        idx = cache.kept[v]                # strictly increasing: each row is added once
        try:                               # the cotangents' values: checked per camera
            g = be.composite_backward(dsemantic[v], ddepth[v], dalpha[v], cache.composite[v])
        except ValueError:
            _check_finite_cotangents(dsemantic, ddepth, dalpha)   # the message names camera v
            raise
        pg = be.project_backward(ProjectedCotangents(dmeans2d=g.dmeans2d, dconics=g.dconics,
                                                     ddepths=g.ddepths), cache.projection[v])
        be.add_rows(dmeans, idx, pg.dmeans)
        be.add_rows(dquats, idx, pg.dquats)
        be.add_rows(dscales, idx, pg.dscales)
        be.add_rows(dopac if shared_o else dopac[v], idx, g.dopacities)
        be.add_rows(dcolors if shared_c else dcolors[v], idx, g.dcolors)
    dts = cache.dtypes
    return RenderGrads(dmeans.astype(dts[0]), dquats.astype(dts[1]), dscales.astype(dts[2]),
                       dopac.astype(dts[3]), dcolors.astype(dts[4]))
