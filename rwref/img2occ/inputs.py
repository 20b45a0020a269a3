"""From a data sample to the model's inputs and the 2D training targets (with checks).

    inputs, targets = prepare_sample(sample, spec)      # sample: rwref.data.dataset.TinySample

``Img2OccInputs``: the network input x (V, 5, H, W), the sample's constant
geometry (lifting coordinates, frustum masks, viewmats, ...) and, for a stereo model
(``ModelSpec.stereo``), the previous keyframe (``PreviousFrame``: its network input and
the camera-to-camera poses; built from a data set by ``previous_frame.py``; None, the
default, for a monocular model, which ignores it anyway). ``Img2OccTargets``:
the sparse 2D labels (semantics with 255 = unlabelled, LiDAR camera-z depth with
0 = none) and the mask of the pixels that supervise.

Which pixels supervise: a pixel with both a semantic label and a depth whose
3D point (back-projected with K and cam_to_ego) lies inside the occupancy grid.
A LiDAR return beyond the grid cannot be explained by any voxel: its ray leaves
the grid through free space, so the cross-entropy would push a wrong voxel on
that ray to be occupied. Such pixels are dropped (docs/paper-notes.md).

Bad input raises ValueError naming the array: a wrong number of cameras, images
of the wrong size or dtype, labels of the wrong shape or missing.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array, check_shape
from .geometry import (backproject_pixels, camera_centres, gaussian_frustum, image_tensor,
                       lifting_coords, positional_channels, viewmats_from_cam_to_ego,
                       voxel_centres)
from .encoder import STRIDE

__all__ = ["SampleGeometry", "PreviousFrame", "Img2OccInputs", "Img2OccTargets", "build_geometry",
           "prepare_inputs", "prepare_targets", "prepare_sample", "check_cameras",
           "load_2d_sample"]

IGNORE = 255


class SampleGeometry(NamedTuple):
    coords: np.ndarray        # (V, N, 2) feature-map pixel coordinates of the voxel centres
    in_front: np.ndarray      # (V, N) bool, z > NEAR_LIFT
    z: np.ndarray             # (V, N) camera depth of the voxel centres
    frustum: np.ndarray       # (V, N) bool, anchors that spawn a Gaussian for camera v
    centres: np.ndarray       # (N, 3) float64 voxel centres, [x, y, z] C order
    cam_centres: np.ndarray   # (V, 3)
    viewmats: np.ndarray      # (V, 4, 4) ego -> camera
    Ks: np.ndarray            # (V, 3, 3)
    positional: np.ndarray    # (5, X, Y, Z) (the last channel is filled in by the model)
    image_hw: tuple


class PreviousFrame(NamedTuple):
    """The previous keyframe of a stereo model's input (``stereo_head.py``)."""
    x_prev: np.ndarray            # (V, 5, H, W) its network input, as x
    T_prev_from_cur: np.ndarray   # (V, 4, 4) float64, current camera v -> previous camera v
    # (V, C, H/4, W/4) its context features, if already computed (the model then does not
    # run the encoder on x_prev; they are a constant either way)
    features: np.ndarray | None = None


class Img2OccInputs(NamedTuple):
    x: np.ndarray             # (V, 5, H, W)
    geometry: SampleGeometry
    previous: PreviousFrame | None = None   # the previous keyframe (stereo models only)


class Img2OccTargets(NamedTuple):
    labels: np.ndarray        # (V, H, W) int64, IGNORE where unlabelled
    depth: np.ndarray         # (V, H, W) float, 0 where unlabelled
    mask: np.ndarray          # (V, H, W) bool, the supervising pixels
    depth_fm: np.ndarray      # (V, H/4, W/4) nearest supervising depth per feature pixel, 0 = none
    sem_fm: np.ndarray        # (V, H/4, W/4) int64 class of that nearest point, IGNORE = none


def check_cameras(spec, images, K, cam_to_ego) -> None:
    """Number of cameras, image size and dtype against the model spec."""
    V = spec.num_cameras
    H, W = spec.image_hw
    if not isinstance(images, np.ndarray) or images.ndim != 4:
        raise ValueError(f"images: expected an array (V, H, W, 3), got "
                         f"{getattr(images, 'shape', type(images).__name__)}")
    if images.shape[0] != V:
        raise ValueError(f"images: {images.shape[0]} camera images, the model expects {V}")
    if images.shape[1:] != (H, W, 3):
        raise ValueError(f"images: each image is {images.shape[1]}x{images.shape[2]}x"
                         f"{images.shape[3]} (HxWxC), the model expects {H}x{W}x3")
    if images.dtype != np.uint8:
        raise ValueError(f"images: expected uint8 RGB, got dtype {images.dtype}")
    check_array("K", np.asarray(K, np.float64), (V, 3, 3))
    check_array("cam_to_ego", np.asarray(cam_to_ego, np.float64), (V, 4, 4))


_GEOMETRY_CACHE: dict = {}


def build_geometry(spec, K, cam_to_ego) -> SampleGeometry:
    """The constant geometry of a rig (cached by the bytes of K and cam_to_ego)."""
    K = np.asarray(K, np.float64)
    cam_to_ego = np.asarray(cam_to_ego, np.float64)
    key = (tuple(spec.range_min), tuple(spec.range_max), spec.voxel_size, tuple(spec.image_hw),
           K.tobytes(), cam_to_ego.tobytes())
    if key in _GEOMETRY_CACHE:
        return _GEOMETRY_CACHE[key]
    grid = spec.grid
    centres = voxel_centres(grid).reshape(-1, 3)
    coords, in_front, z = lifting_coords(centres, cam_to_ego, K, STRIDE)
    frustum = gaussian_frustum(centres, cam_to_ego, K, spec.image_hw)
    pos = positional_channels(grid, np.zeros(grid.shape))
    geom = SampleGeometry(coords, in_front, z, frustum, centres, camera_centres(cam_to_ego),
                          viewmats_from_cam_to_ego(cam_to_ego), K, pos, tuple(spec.image_hw))
    if len(_GEOMETRY_CACHE) > 8:
        _GEOMETRY_CACHE.clear()
    _GEOMETRY_CACHE[key] = geom
    return geom


def prepare_inputs(spec, images, K, cam_to_ego, dtype=np.float32) -> Img2OccInputs:
    check_cameras(spec, images, K, cam_to_ego)
    return Img2OccInputs(image_tensor(images, dtype), build_geometry(spec, K, cam_to_ego))


def prepare_targets(spec, sem2d, depth2d, K, cam_to_ego, dtype=np.float32) -> Img2OccTargets:
    """The sparse labels and the supervision mask (see the module docstring)."""
    V = spec.num_cameras
    H, W = spec.image_hw
    if sem2d is None or depth2d is None:
        raise ValueError("2D labels are missing: the sample has no semantic or depth labels "
                         "(run `rwref data labels2d DIR` or check the LiDAR files)")
    check_shape("sem2d", sem2d, (V, H, W))
    check_shape("depth2d", depth2d, (V, H, W))
    if sem2d.dtype != np.uint8:
        raise ValueError(f"sem2d: expected uint8 (255 = unlabelled), got {sem2d.dtype}")
    depth2d = np.asarray(depth2d)
    lab = (sem2d != IGNORE) & np.isfinite(depth2d) & (depth2d > 0)
    bad = lab & (sem2d > 16)
    if bad.any():
        v, i, j = (int(a[0]) for a in np.nonzero(bad))
        raise ValueError(f"sem2d: label {int(sem2d[v, i, j])} at camera {v} pixel ({i}, {j}) "
                         f"is not a LiDAR class 0..16")
    # back-project the labelled pixels and keep those inside the grid
    v_idx, i_idx, j_idx = np.nonzero(lab)
    pe = backproject_pixels(v_idx, i_idx, j_idx, depth2d[v_idx, i_idx, j_idx], K, cam_to_ego)
    lo, hi = np.asarray(spec.range_min), np.asarray(spec.range_max)
    inside = np.all((pe >= lo) & (pe < hi), axis=1)
    mask = np.zeros(lab.shape, bool)
    mask[v_idx[inside], i_idx[inside], j_idx[inside]] = True
    labels = np.where(mask, sem2d, IGNORE).astype(np.int64)
    depth = np.where(mask, depth2d, 0).astype(dtype)
    depth_fm, sem_fm = feature_targets(depth, labels, mask)
    return Img2OccTargets(labels, depth, mask, depth_fm, sem_fm)


def feature_targets(depth: np.ndarray, labels: np.ndarray, mask: np.ndarray,
                    stride: int = STRIDE):
    """(V, H, W) -> (depth_fm, sem_fm) (V, H/s, W/s): the nearest supervising point inside
    each s x s block (depth 0 and class IGNORE where the block has none). BEVDepth's rule:
    the front-most point is the one the pixel sees. Targets of the auxiliary losses."""
    V, H, W = depth.shape
    h, w = H // stride, W // stride
    blocks = lambda a: a.reshape(V, h, stride, w, stride).transpose(0, 1, 3, 2, 4).reshape(
        V, h, w, stride * stride)                                   # noqa: E731
    d = blocks(np.where(mask, depth, np.inf))
    k = np.argmin(d, axis=-1)[..., None]
    near = np.take_along_axis(d, k, axis=-1)[..., 0]
    cls = np.take_along_axis(blocks(labels), k, axis=-1)[..., 0]
    found = np.isfinite(near)
    return (np.where(found, near, 0).astype(depth.dtype),
            np.where(found, cls, IGNORE).astype(np.int64))


def feature_depth(depth: np.ndarray, mask: np.ndarray, stride: int = STRIDE) -> np.ndarray:
    """The depth part of :func:`feature_targets`."""
    return feature_targets(depth, np.zeros(depth.shape, np.int64), mask, stride)[0]


def load_2d_sample(spec, dataset, i: int, dtype=np.float32):
    """(images, K, cam_to_ego, Img2OccTargets) of sample ``i``, read without its 3D
    occupancy (a TinyDataset's ``cameras(i)`` and ``labels2d(i)``): all that the 2D-only
    steps need (the encoder warm-up, the surface layers)."""
    images, K, cam_to_ego = dataset.cameras(i)
    depth2d, sem2d = dataset.labels2d(i)
    check_cameras(spec, images, K, cam_to_ego)
    return images, K, cam_to_ego, prepare_targets(spec, sem2d, depth2d, K, cam_to_ego, dtype)


def prepare_sample(sample, spec, dtype=np.float32):
    """TinySample -> (Img2OccInputs, Img2OccTargets)."""
    inputs = prepare_inputs(spec, sample.images, sample.K, sample.cam_to_ego, dtype)
    targets = prepare_targets(spec, getattr(sample, "sem2d", None),
                              getattr(sample, "depth2d", None), sample.K, sample.cam_to_ego,
                              dtype)
    return inputs, targets
