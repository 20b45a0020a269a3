"""render(): splat a set of 3D Gaussians into a rig of V cameras (Eq. 1-5 chained).

Per camera v (DESIGN.md §4 "Splatting"):

    Eq. 2-3   (means2d, conics, depths, radii) = project_forward(means, quats, scales,
                                                                 viewmats[v], Ks[v])
    tiles     bin the projected Gaussians into 16 x 16 tiles, sorted by camera z
    Eq. 4-5   (semantic[v], depth[v], alpha[v]) = composite_forward(means2d, conics,
                                                     opacities[v], colors[v], depths, ...)

``backend`` picks the twins: "numpy" runs the readable references
(:func:`camera_candidates`, ``projection.project_forward`` / ``project_backward``
and ``composite_numpy``), "numba" their parallel Numba twins
(``projection_numba.camera_candidates_numba``, ``project_forward_numba`` /
``project_backward_numba`` and ``composite_numba``), in the forward and in the
backward; the RenderCache records which.

Before projecting, each camera keeps only a cheap superset of the Gaussians the
projection would not cull (:func:`camera_candidates`): in a ring of six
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
the tile cut and depth order; see ``composite_numpy``).

Shapes: means (N, 3), quats (N, 4) (w, x, y, z), scales (N, 3), opacities (N,)
or (V, N), colors (N, C) or (V, N, C), viewmats (V, 4, 4) world->camera
(OpenCV), Ks (V, 3, 3), background (C,) -> semantic (V, H, W, C),
depth (V, H, W), alpha (V, H, W).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..nn.checks import check_array, check_finite, check_in_range
from . import composite_numba, composite_numpy
from .camera_scatter import add_rows_numba, add_rows_numpy, take_rows_numba, take_rows_numpy
from .composite_numpy import CompositeOutputs
from .projection import (RADIUS_SIGMAS, ProjectedCotangents, clamp_limits, project_backward,
                         project_forward)
from .projection_numba import (camera_candidates_numba, project_backward_numba,
                               project_forward_numba)
from .validate import validate_gaussians

__all__ = ["BACKENDS", "PROJECTIONS", "RenderOutputs", "RenderGrads", "RenderCache",
           "camera_candidates", "render", "render_backward"]

BACKENDS = {"numpy": composite_numpy, "numba": composite_numba}          # the compositors
PROJECTIONS = {"numpy": (project_forward, project_backward),              # Eq. 2-3
               "numba": (project_forward_numba, project_backward_numba)}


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
    composite: tuple         # V CompositeCache
    backend: str             # "numpy" | "numba": which projection and compositor ran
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


def camera_candidates(means, scales, viewmat, K, width: int, height: int, near: float,
                      far: float, eps2d: float = 0.3) -> np.ndarray:
    """Indices of the Gaussians that ``project_forward`` might keep: a cheap superset.

    A ring of cameras sees each Gaussian from one or two cameras, so projecting
    everything into every camera wastes most of the work. A Gaussian is
    certainly culled by the projection if its camera z is outside [near, far]
    (with a 1e-6 relative margin), or if even an upper bound of its box misses
    the image. The bound: Sigma'_00 = j^T Sigma_c j + eps2d with j the first
    row of the EWA Jacobian, |j|^2 <= (fx/z)^2 (1 + L^2) (L = the larger clamp
    limit of x/z), and j^T Sigma_c j <= |j|^2 max(scale)^2; the radius is then
    at most 3.33 sqrt(.) + 1 px (the ceil), to which we add 1 % and 2 px.
    Projecting only these rows gives exactly the same result (the projection is
    per Gaussian); the others get zero gradient, as culled rows do.
    """
    cam = means @ viewmat[:3, :3].T + viewmat[:3, 3]
    z = cam[:, 2]
    ok = (z >= near * (1.0 - 1e-6)) & (z <= far * (1.0 + 1e-6))
    zs = np.where(ok, z, 1.0)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    lxn, lxp, lyn, lyp = clamp_limits(K, width, height)
    s_max = np.abs(scales).max(axis=1) if scales.shape[0] else np.zeros(0)
    rx = 1.01 * RADIUS_SIGMAS * np.sqrt((fx / zs * s_max) ** 2 * (1 + max(lxn, lxp) ** 2)
                                        + eps2d) + 2.0
    ry = 1.01 * RADIUS_SIGMAS * np.sqrt((fy / zs * s_max) ** 2 * (1 + max(lyn, lyp) ** 2)
                                        + eps2d) + 2.0
    u = fx * cam[:, 0] / zs + cx
    v = fy * cam[:, 1] / zs + cy
    ok &= (u + rx > 0) & (u - rx < width) & (v + ry > 0) & (v - ry < height)
    return np.flatnonzero(ok)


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
    validate_gaussians(means, quats, scales, opac_v[0], colors_v[0])
    # Per-camera attributes: every camera's values at once, so that the index of a bad
    # value names its camera. The cameras' rows are not checked again below.
    if opacities.ndim == 2:
        check_finite("opacities", opacities)
        check_in_range("opacities", opacities, 0.0, 1.0)
    if colors.ndim == 3:
        check_finite("colors", colors)
    C = colors.shape[-1]
    check_array("background", np.asarray(background), (C,))
    dtype = np.result_type(means, quats, scales, opacities, colors)
    comp = BACKENDS[backend]
    project = PROJECTIONS[backend][0]
    candidates = camera_candidates_numba if backend == "numba" else camera_candidates
    _rows = take_rows_numba if backend == "numba" else take_rows_numpy   # a[idx] (axis 0)

    semantic = np.empty((V, height, width, C), dtype)
    depth = np.empty((V, height, width), dtype)
    alpha = np.empty((V, height, width), dtype)
    # Made contiguous once, not once per camera inside the candidate pass (a column-major
    # means cost a 62k-row copy per camera in the (b) scene of `rwref bench splat`).
    means, quats, scales = (np.ascontiguousarray(a) for a in (means, quats, scales))
    kept, proj_caches, comp_caches = [], [], []
    for v in range(V):
        idx = candidates(means, scales, viewmats[v], Ks[v], width, height, near, far)
        # The scene's values were checked once above: the cameras' rows are not checked
        # again (only the projected means2d, conics and depths are).
        proj, pcache = project(_rows(means, idx), _rows(quats, idx), _rows(scales, idx),
                               viewmats[v], Ks[v], width, height, near=near, far=far,
                               check_finite=False)
        _, ccache = comp.composite_forward(       # straight into camera v's slices
            proj.means2d.astype(dtype), proj.conics.astype(dtype), _rows(opac_v[v], idx),
            _rows(colors_v[v], idx), proj.depths.astype(dtype), proj.radii, width, height,
            background, out=CompositeOutputs(semantic[v], depth[v], alpha[v]),
            check_attributes=False)
        kept.append(idx)
        proj_caches.append(pcache)
        comp_caches.append(ccache)
    cache = RenderCache(tuple(kept), tuple(proj_caches), tuple(comp_caches), backend,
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
    comp = BACKENDS[cache.backend]
    project_bwd = PROJECTIONS[cache.backend][1]
    add_rows = add_rows_numba if cache.backend == "numba" else add_rows_numpy
    dmeans = np.zeros((n, 3))
    dquats = np.zeros((n, 4))
    dscales = np.zeros((n, 3))
    shared_o, shared_c = len(cache.opacities_shape) == 1, len(cache.colors_shape) == 2
    dopac = np.zeros(n if shared_o else (V, n))
    dcolors = np.zeros((n, C) if shared_c else (V, n, C))
    for v in range(V):
        idx = cache.kept[v]                # strictly increasing: each row is added once
        try:                               # the cotangents' values: checked per camera
            g = comp.composite_backward(dsemantic[v], ddepth[v], dalpha[v], cache.composite[v])
        except ValueError:
            _check_finite_cotangents(dsemantic, ddepth, dalpha)   # the message names camera v
            raise
        pg = project_bwd(ProjectedCotangents(dmeans2d=g.dmeans2d, dconics=g.dconics,
                                             ddepths=g.ddepths), cache.projection[v])
        add_rows(dmeans, idx, pg.dmeans)
        add_rows(dquats, idx, pg.dquats)
        add_rows(dscales, idx, pg.dscales)
        add_rows(dopac if shared_o else dopac[v], idx, g.dopacities)
        add_rows(dcolors if shared_c else dcolors[v], idx, g.dcolors)
    dts = cache.dtypes
    return RenderGrads(dmeans.astype(dts[0]), dquats.astype(dts[1]), dscales.astype(dts[2]),
                       dopac.astype(dts[3]), dcolors.astype(dts[4]))
