"""Multi-frame 2D labels (paper §III-A, "3D Occupancy prediction with Multi-frame 2D
Labels"): Eq. 6-7 on the cameras of the neighbouring keyframes.

The Gaussians predicted for keyframe t live in frame t's ego frame. A keyframe
s = t + j of the same scene (0 < |j| <= K) has its own cameras (intrinsics K_s,
camera -> ego_s transforms C_s), its own ego -> global pose E_s and its own 2D labels
(LiDAR of frame s projected into its cameras, ``rwref/data/labels2d.py``). Camera u of
frame s sees a point p of frame t's ego frame at

    p_cam = C_{s,u}^-1 E_s^-1 E_t p,        viewmat_u = (E_t^-1 E_s C_{s,u})^-1

(neighbour_cam_from_ego_s @ ego_s_from_global @ global_from_ego_t). The camera ->
ego_t transform E_t^-1 E_s C_{s,u} is built with ``rwref.data.transforms.compose``,
as ``TinyDataset.cameras`` folds a camera's own ego pose into the LiDAR keyframe's,
and inverted by ``geometry.viewmats_from_cam_to_ego``. The neighbour's depth labels
are camera z of its own cameras, which is what ``render`` writes for that viewmat.

Objective (Eq. 7 on more cameras). For the V' neighbour cameras u (6 per neighbour
frame), with the Gaussians of frame t decoded for camera u (view-dependent opacity
o_u and class colours s_u, ``model.Img2Occ.decode_cameras``):

    (S'_u, D'_u, A'_u) = render(mu, q, sigma, o_u, s_u; viewmat_u, K_u)       Eq. 1-5
    L_nb = L_sem(S', t', m') + depth_weight L_dep(D', d', m')                 Eq. 6-7

L_sem: the class-weighted NLL of the rendered probabilities, pooled over the
supervising pixels of all neighbour cameras; L_dep: 1 - Pearson r (Eq. 6) per
neighbour image, averaged over the images with >= 2 supervising pixels
(``losses.img2occ_loss_forward``, the current frame's own functions). Training adds
it with a weight: L = L_i2o(t) + neighbour_weight L_nb.

Optionally (not in the paper; off by default, ``metric_depth_weight`` here, the
trainer's ``neighbour_metric_depth_weight``) the scale-aware depth term of the current
frame, ``auxiliary_losses.metric_depth_loss_forward``, on the neighbour cameras too:

    L_nb += metric_depth_weight L_md(D', d', m'),   L_md = (1/n) sum |D' - d'| / d'

Eq. 6 is blind to the depth's scale; the neighbours see frame t's Gaussians from
other places, so a wrong scale shows there as a wrong depth at every pixel.

Backward: (dS', dD') = ``img2occ_loss_backward``(dL_nb) (plus, with L_md,
metric_depth_weight dL_nb sign(D' - d') / (n d') added to dD') and, per neighbour camera,
``render_backward``(dS'_u, dD'_u, dA'_u = 0) -> (dmu, dq, dsigma, do_u, ds_u) of that
camera's Gaussians (a Gaussian seen by several cameras collects each one's share in
the model's scatter-add). No second renderer: every camera goes through
``rwref.splat.render``. Non-differentiable points: those of the rasterizer (the alpha
clamp and 1/255 skip, the early stop, the integer radius, tile and off-image cuts,
the depth order; ``rwref/splat/render.py``); the masks below are constants.

Which neighbour pixels supervise (moving objects must not smear). Frame t's
Gaussians hold every object where it was at time t; frame s's labels show it where it
was at time s. Along a neighbour ray the two scenes differ exactly where a moving
object occupies the ray at time t or at time s, so a neighbour pixel is dropped when

  * its label is a dynamic class (``rwref.data.classes.DYNAMIC_CLASSES``: vehicles,
    cyclists, people, "others"): the ray hits an object at time s that frame t may
    not hold there;
  * it lies inside the projection of a dynamic-class annotation box of frame t (moved
    into camera u by the poses above): frame t's Gaussians of that object may hide
    the static background that camera u saw at time s ("smear" of the object along its
    path if this were not masked);
  * it lies inside the projection of a dynamic box of frame s (the object of the
    first rule, with its pixels of other labels: LiDAR points on its outline that
    carry the road's class).

A box projects to the smallest pixel rectangle that holds the projections of its
corners in front of the near plane z = 0.1 m (no LiDAR label is nearer) and of its
edges' crossings of that plane, i.e. of the part of the box in front of the
camera: a superset of the object's silhouette (pixel (i, j) is inside when its centre
(j + 0.5, i + 0.5) is). Parked vehicles are masked too: neither the labels nor the
boxes say which ones move, and the current frame still supervises them. The
inside-grid rule of the current frame applies as well, in frame t's grid
(``inputs.prepare_targets`` with the neighbour cameras' camera -> ego_t transforms).

A neighbour outside the scene (t - j before its first keyframe, t + j after its last)
is skipped, never taken from another scene: ``neighbour_indices``. ``load_neighbours``
reads a neighbour through the data set's own readers (``TinyDataset.calibration``,
``labels2d``, ``ego_to_global`` and the annotation table): no images.

Shapes: V' neighbour cameras, N anchors, H x W images, C rendered channels (18).
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from ..data.classes import DYNAMIC_CLASSES, OCC3D_CLASSES, RAW_TO_MERGED_NAME
from ..data.transforms import check_rigid, compose, invert_transform
from ..core.checks import check_array, check_shape
from ..splat.render import render, render_backward
from .auxiliary_losses import (MetricDepthCache, metric_depth_loss_backward,
                               metric_depth_loss_forward)
from .geometry import camera_centres, gaussian_frustum, viewmats_from_cam_to_ego, voxel_centres
from .inputs import IGNORE, prepare_targets
from .losses import LossValues, img2occ_loss_backward, img2occ_loss_forward
from .voxel_head import NUM_SEM_CLASSES

__all__ = ["CameraGaussians", "NeighbourViews", "NeighbourTargets", "Neighbours",
           "MultiFrameOutputs", "MultiFrameCache", "neighbour_indices", "neighbour_views",
           "cameras_in_frame_t",
           "box_corners", "box_pixel_mask", "neighbour_targets", "stack_views", "stack_neighbours",
           "dynamic_boxes", "load_neighbours", "multiframe_loss_forward",
           "multiframe_loss_backward", "VoxelCotangents", "NeighbourTermCache",
           "neighbour_term_forward", "neighbour_term_backward", "BOX_NEAR"]

BOX_NEAR = 0.1      # m: the near plane boxes are clipped at (labels2d's min_depth)

# The 12 edges of a box whose corners are numbered as in ``box_corners``.
_EDGES = np.array([(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4),
                   (0, 4), (1, 5), (2, 6), (3, 7)])


class CameraGaussians(NamedTuple):
    """The Gaussians one camera renders (e.g. the anchors of its frustum)."""
    means: np.ndarray        # (M, 3) frame t's ego frame
    quats: np.ndarray        # (M, 4) (w, x, y, z)
    scales: np.ndarray       # (M, 3)
    opacities: np.ndarray    # (M,)
    colors: np.ndarray       # (M, C)


class NeighbourViews(NamedTuple):
    viewmats: np.ndarray     # (V', 4, 4) frame t's ego -> neighbour camera
    Ks: np.ndarray           # (V', 3, 3)
    cam_to_ego: np.ndarray   # (V', 4, 4) neighbour camera -> frame t's ego
    cam_centres: np.ndarray  # (V', 3) in frame t's ego frame
    frustum: np.ndarray      # (V', N) bool, anchors that spawn a Gaussian for the camera
    offsets: np.ndarray      # (V',) int, s - t of each camera's keyframe
    image_hw: tuple


class NeighbourTargets(NamedTuple):
    labels: np.ndarray       # (V', H, W) int64, IGNORE where not supervising
    depth: np.ndarray        # (V', H, W) camera z of the neighbour camera, 0 = none
    mask: np.ndarray         # (V', H, W) bool, the supervising pixels
    dynamic: np.ndarray      # (V', H, W) bool, the pixels the moving-object rule removed


class Neighbours(NamedTuple):
    views: NeighbourViews
    targets: NeighbourTargets


class MultiFrameOutputs(NamedTuple):
    values: LossValues       # total = L_nb, sem, dep over the neighbour cameras
    semantic: np.ndarray     # (V', H, W, C)
    depth: np.ndarray        # (V', H, W)
    alpha: np.ndarray        # (V', H, W)


class MultiFrameCache(NamedTuple):
    renders: tuple           # V' RenderCache, one per neighbour camera
    loss: tuple              # Img2OccLossCache
    metric: MetricDepthCache | None = None   # L_md's, when metric_depth_weight > 0
    metric_depth_weight: float = 0.0


class VoxelCotangents(NamedTuple):
    """Cotangents of the per-anchor volume outputs (flattened over the grid) and the
    anchor decoder's gradients, from the Gaussians of the neighbour cameras."""
    ddensity: np.ndarray     # (N,)
    dsem: np.ndarray         # (N, 17)
    dscale: np.ndarray       # (N, 3)
    dfeatures: np.ndarray    # (N, w)
    anchor_grads: dict       # the anchor decoder's params (names without "anchors.")


class NeighbourTermCache(NamedTuple):
    cameras: tuple           # the model's per-camera decode caches
    loss: MultiFrameCache
    shape: tuple             # (N, w)
    dtype: np.dtype


# ---------------------------------------------------------------------------- data
def neighbour_indices(i: int, scene_range: tuple, k: int) -> list:
    """Sample indices t-k .. t+k of sample i's scene without i itself, in time order;
    those outside the scene's [start, end) are skipped."""
    if k < 0:
        raise ValueError(f"multi_frame: expected k >= 0, got {k}")
    start, end = scene_range
    if not start <= i < end:
        raise ValueError(f"sample {i} is not in its scene's range [{start}, {end})")
    return [s for s in range(max(start, i - k), min(end, i + k + 1)) if s != i]


def neighbour_views(spec, K, cam_to_ego, ego_to_global_t, ego_to_global_s,
                    offset: int = 0) -> NeighbourViews:
    """The cameras of neighbour keyframe s in frame t's ego frame (module docstring).

    K (V, 3, 3) and cam_to_ego (V, 4, 4) of frame s (camera -> ego_s), the two
    ego -> global poses (4, 4). ``offset`` = s - t names the frame in errors."""
    what = f"neighbour frame t{offset:+d}"
    K = np.asarray(K, np.float64)
    cam_to_ego = np.asarray(cam_to_ego, np.float64)
    dims = check_array(f"K ({what})", K, ("V", 3, 3))
    check_array(f"cam_to_ego ({what})", cam_to_ego, ("V", 4, 4), dims)
    check_rigid("ego_to_global (frame t)", ego_to_global_t)
    check_rigid(f"ego_to_global ({what})", ego_to_global_s)
    for v in range(dims["V"]):
        check_rigid(f"cam_to_ego ({what}, camera {v})", cam_to_ego[v])
    c2e_t = cameras_in_frame_t(cam_to_ego, ego_to_global_t, ego_to_global_s)
    centres = voxel_centres(spec.grid).reshape(-1, 3)
    return NeighbourViews(viewmats_from_cam_to_ego(c2e_t), K, c2e_t, camera_centres(c2e_t),
                          gaussian_frustum(centres, c2e_t, K, spec.image_hw),
                          np.full(dims["V"], int(offset), np.int64), tuple(spec.image_hw))


def cameras_in_frame_t(cam_to_ego_s, ego_to_global_t, ego_to_global_s) -> np.ndarray:
    """(V, 4, 4) camera -> ego_t transforms E_t^-1 E_s C_{s,u} of frame s's cameras
    C_s (V, 4, 4) (camera -> ego_s), given both ego -> global poses (module docstring).
    Unchecked: ``neighbour_views`` and ``previous_frame.py`` check their inputs."""
    t_from_s = compose(invert_transform(ego_to_global_t), ego_to_global_s)
    return np.stack([compose(t_from_s, c) for c in np.asarray(cam_to_ego_s, np.float64)])


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """(A, 7) boxes (x, y, z centre, w, l, h, yaw; length along the heading, nuScenes'
    wlh) -> (A, 8, 3) corners: the bottom face 0-3, then the top face 4-7."""
    check_array("boxes", boxes, ("A", 7))
    x, y, z, w, l, h, yaw = (boxes[:, k:k + 1] for k in range(7))
    sx = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * 0.5
    sy = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * 0.5
    sz = np.array([-1, -1, -1, -1, 1, 1, 1, 1]) * 0.5
    dx, dy = sx * l, sy * w
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([x + c * dx - s * dy, y + s * dx + c * dy, z + sz * h], axis=-1)


def box_pixel_mask(boxes: np.ndarray, viewmat: np.ndarray, K: np.ndarray, image_hw,
                   near: float = BOX_NEAR) -> np.ndarray:
    """(H, W) bool: the pixels inside the projected rectangle of any box (module
    docstring). boxes (A, 7) in the frame ``viewmat`` (4, 4) maps to the camera."""
    H, W = (int(n) for n in image_hw)
    check_array("viewmat", viewmat, (4, 4))
    check_array("K", K, (3, 3))
    corners = box_corners(boxes)
    mask = np.zeros((H, W), bool)
    if corners.shape[0] == 0:
        return mask
    cam = corners @ viewmat[:3, :3].T + viewmat[:3, 3]              # (A, 8, 3)
    z = cam[..., 2]
    za, zb = z[:, _EDGES[:, 0]], z[:, _EDGES[:, 1]]                  # (A, 12)
    cross = (za - near) * (zb - near) < 0
    f = np.where(cross, (near - za) / np.where(cross, zb - za, 1.0), 0.0)
    a, b = cam[:, _EDGES[:, 0]], cam[:, _EDGES[:, 1]]
    pts = np.concatenate([cam, a + f[..., None] * (b - a)], axis=1)  # (A, 20, 3)
    ok = np.concatenate([z >= near, cross], axis=1)
    uvw = pts @ np.asarray(K, np.float64).T
    zs = np.where(ok, uvw[..., 2], 1.0)
    u = np.where(ok, uvw[..., 0] / zs, np.nan)
    v = np.where(ok, uvw[..., 1] / zs, np.nan)
    seen = ok.any(axis=1)
    if not seen.any():
        return mask
    u, v = u[seen], v[seen]
    # pixel j is inside [u0, u1] when its centre j + 0.5 is
    j0 = np.clip(np.ceil(np.nanmin(u, axis=1) - 0.5), 0, W).astype(np.int64)
    j1 = np.clip(np.floor(np.nanmax(u, axis=1) - 0.5) + 1, 0, W).astype(np.int64)
    i0 = np.clip(np.ceil(np.nanmin(v, axis=1) - 0.5), 0, H).astype(np.int64)
    i1 = np.clip(np.floor(np.nanmax(v, axis=1) - 0.5) + 1, 0, H).astype(np.int64)
    for r0, r1, c0, c1 in zip(i0, i1, j0, j1):
        mask[r0:r1, c0:c1] = True
    return mask


def neighbour_targets(spec, sem2d, depth2d, views: NeighbourViews, boxes,
                      dtype=np.float32) -> NeighbourTargets:
    """The supervising pixels of one neighbour frame's labels (module docstring).

    sem2d (V, H, W) uint8 (255 = none), depth2d (V, H, W) (0 = none), ``views`` of that
    frame (``neighbour_views``), boxes (A, 7) dynamic boxes in frame t's ego frame."""
    V = views.viewmats.shape[0]
    H, W = views.image_hw
    what = f"neighbour frame t{int(views.offsets[0]):+d}" if V else "neighbour frame"
    if sem2d is None or depth2d is None:
        raise ValueError(f"2D labels of the {what} are missing")
    check_shape(f"sem2d ({what})", sem2d, (V, H, W))
    check_shape(f"depth2d ({what})", depth2d, (V, H, W))
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    check_array(f"boxes ({what})", boxes, (None, 7))
    t = prepare_targets(spec, sem2d, depth2d, views.Ks, views.cam_to_ego, dtype)
    dynamic = np.isin(sem2d, DYNAMIC_CLASSES)
    for u in range(V):
        dynamic[u] |= box_pixel_mask(boxes, views.viewmats[u], views.Ks[u], (H, W))
    mask = t.mask & ~dynamic
    return NeighbourTargets(np.where(mask, t.labels, IGNORE), np.where(mask, t.depth, 0),
                            mask, dynamic)


def stack_views(parts: Sequence[NeighbourViews]) -> NeighbourViews:
    """The cameras of several neighbour frames, one frame after the other."""
    if not parts:
        raise ValueError("stack_views: no neighbour frames")
    if len({tuple(p.image_hw) for p in parts}) != 1:
        raise ValueError(f"stack_views: image sizes differ: {[p.image_hw for p in parts]}")
    return NeighbourViews(*(np.concatenate([p[k] for p in parts])
                            for k in range(len(NeighbourViews._fields) - 1)), parts[0].image_hw)


def stack_neighbours(parts: Sequence[Neighbours]) -> Neighbours:
    """One Neighbours of several frames' (their cameras one after the other)."""
    if not parts:
        raise ValueError("stack_neighbours: no neighbour frames")
    targets = NeighbourTargets(*(np.concatenate([p.targets[k] for p in parts])
                                 for k in range(len(NeighbourTargets._fields))))
    return Neighbours(stack_views([p.views for p in parts]), targets)


def dynamic_boxes(dataset, i: int, ref_ego_to_global) -> np.ndarray:
    """(A, 7) dynamic-class annotation boxes of sample ``i`` in the ego frame of
    ``ref_ego_to_global`` (``rwref.data.sequences.boxes_in_frame``)."""
    from ..data.sequences import boxes_in_frame
    db = dataset.db
    anns = db.sample_annotations(dataset.index[i][2].token)
    cats = [db.category_of(a).name for a in anns]
    keep = [j for j, c in enumerate(cats)        # the static ones need no pose arithmetic
            if OCC3D_CLASSES.index(RAW_TO_MERGED_NAME.get(c, "others")) in DYNAMIC_CLASSES]
    boxes, _ = boxes_in_frame([anns[j] for j in keep], [cats[j] for j in keep],
                              ref_ego_to_global)
    return boxes


def load_neighbours(dataset, i: int, spec, k: int, dtype=np.float32) -> Neighbours | None:
    """The neighbour keyframes t-k .. t+k of sample ``i`` (a ``TinyDataset``): their
    cameras, poses and 2D labels (no images), masked for moving objects; None when the
    scene has no other keyframe in reach (or k = 0)."""
    frames = neighbour_indices(i, dataset.scene_ranges[dataset.index[i][0]], k)
    if not frames:
        return None
    e2g_t = dataset.ego_to_global(i)
    boxes_t = dynamic_boxes(dataset, i, e2g_t)
    parts = []
    for s in frames:
        K, c2e = dataset.calibration(s)
        depth2d, sem2d = dataset.labels2d(s)
        views = neighbour_views(spec, K, c2e, e2g_t, dataset.ego_to_global(s), s - i)
        boxes = np.concatenate([boxes_t, dynamic_boxes(dataset, s, e2g_t)])
        parts.append(Neighbours(views, neighbour_targets(spec, sem2d, depth2d, views, boxes,
                                                         dtype)))
    return stack_neighbours(parts)


# ---------------------------------------------------------------------------- the op
def multiframe_loss_forward(gaussians: Sequence[CameraGaussians], views: NeighbourViews,
                            targets: NeighbourTargets, background, class_weights=None,
                            depth_weight: float = 1.0, backend: str = "numba",
                            metric_depth_weight: float = 0.0):
    """L_nb: Eq. 6-7 on the neighbour cameras (+ metric_depth_weight L_md, module
    docstring). ``gaussians``: one CameraGaussians per neighbour camera; background (C,).
    -> (MultiFrameOutputs, MultiFrameCache); values.md is L_md (0 when it is off)."""
    if not metric_depth_weight >= 0:
        raise ValueError(f"metric_depth_weight: expected a weight >= 0, got {metric_depth_weight!r}")
    dims = check_array("views.viewmats", views.viewmats, ("V", 4, 4))
    check_array("views.Ks", views.Ks, ("V", 3, 3), dims)
    V = dims["V"]
    H, W = (int(n) for n in views.image_hw)
    check_shape("targets.labels", targets.labels, (V, H, W))
    check_shape("targets.depth", targets.depth, (V, H, W))
    check_shape("targets.mask", targets.mask, (V, H, W))
    if len(gaussians) != V:
        raise ValueError(f"gaussians: {len(gaussians)} camera sets for {V} neighbour cameras")
    background = np.asarray(background)
    C = check_array("background", background, ("C",))["C"]
    outs, caches = [], []
    for u, g in enumerate(gaussians):
        cd = check_array(f"gaussians[{u}].means", g.means, ("M", 3))
        check_array(f"gaussians[{u}].colors", g.colors, ("M", C), cd)
        out, rcache = render(g.means, g.quats, g.scales, g.opacities, g.colors,
                             views.viewmats[u:u + 1], views.Ks[u:u + 1], W, H, background,
                             backend=backend)
        outs.append(out)
        caches.append(rcache)
    semantic, depth, alpha = (np.concatenate([o[k] for o in outs]) for k in range(3))
    values, lcache = img2occ_loss_forward(semantic, depth, targets.labels, targets.depth,
                                          targets.mask, class_weights, depth_weight)
    mcache = None
    if metric_depth_weight:
        md, mcache = metric_depth_loss_forward(depth, targets.depth, targets.mask)
        values = values._replace(total=values.total + metric_depth_weight * md, md=md)
    return (MultiFrameOutputs(values, semantic, depth, alpha),
            MultiFrameCache(tuple(caches), lcache, mcache, float(metric_depth_weight)))


def multiframe_loss_backward(dloss, cache: MultiFrameCache) -> tuple:
    """-> one ``RenderGrads`` (dmeans, dquats, dscales, dopacities, dcolors) per neighbour
    camera, in the shapes of its CameraGaussians."""
    dsem, ddep = img2occ_loss_backward(dloss, cache.loss)
    if cache.metric is not None:
        ddep = ddep + metric_depth_loss_backward(dloss * cache.metric_depth_weight, cache.metric)
    grads = []
    for u, rcache in enumerate(cache.renders):
        g = render_backward(dsem[u:u + 1], ddep[u:u + 1], np.zeros_like(ddep[u:u + 1]), rcache)
        grads.append(g)
    return tuple(grads)


# ---------------------------------------------------------------------------- in the model
def neighbour_term_forward(model, vout, centres, neighbours: Neighbours, class_weights=None,
                           depth_weight: float = 1.0, backend: str = "numba",
                           metric_depth_weight: float = 0.0):
    """L_nb of an Img2Occ forward: frame t's volume outputs ``vout`` decoded for each
    neighbour camera (``Img2Occ.decode_camera``: its frustum's anchors, its camera centre
    for the view-dependent attributes), then ``multiframe_loss_forward``. centres (N, 3)
    voxel centres. -> (LossValues, NeighbourTermCache)."""
    views = neighbours.views
    N = vout.density_logit.size
    dims = check_shape("views.frustum", views.frustum, ("V", N))
    if dims["V"] == 0:
        raise ValueError("neighbours: no neighbour cameras (pass neighbours=None instead)")
    check_array("views.cam_centres", views.cam_centres, ("V", 3), dims)
    check_array("centres", centres, (N, 3))
    per_anchor = model.per_anchor(vout)
    decoded = [model.decode_camera(per_anchor, centres, views.frustum[u], views.cam_centres[u])
               for u in range(dims["V"])]
    out, cache = multiframe_loss_forward([g for g, _ in decoded], views, neighbours.targets,
                                         model.background, class_weights, depth_weight, backend,
                                         metric_depth_weight)
    return out.values, NeighbourTermCache(tuple(c for _, c in decoded), cache,
                                          (N, per_anchor[3].shape[1]), per_anchor[0].dtype)


def neighbour_term_backward(model, dloss, cache: NeighbourTermCache) -> VoxelCotangents:
    """dL_nb -> VoxelCotangents for ``Img2Occ.backward(dvoxels=...)``: the render
    cotangents of each camera's Gaussians through the anchor decoder (the means and
    rotations are constants: fixed voxel centres, identity)."""
    N, w = cache.shape
    dt = cache.dtype
    acc = (np.zeros(N, dt), np.zeros((N, NUM_SEM_CLASSES), dt), np.zeros((N, 3), dt),
           np.zeros((N, w), dt))
    agrads = None
    for g, cam in zip(multiframe_loss_backward(dloss, cache.loss), cache.cameras):
        ga = model.camera_backward(cam, g.dopacities, g.dcolors, g.dscales, acc)
        agrads = ga if agrads is None else {k: agrads[k] + ga[k] for k in ga}
    return VoxelCotangents(*acc, agrads)
