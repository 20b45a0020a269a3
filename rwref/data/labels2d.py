"""2D labels for Img2Occ (Eq. 6-7 targets): LiDAR points projected into each camera.

For one keyframe, every labelled LiDAR point is moved into each camera's OpenCV frame
(x right, y down, z forward), projected with u = fx x/z + cx, v = fy y/z + cy
(DESIGN.md §4: pixel centres at (i + 0.5, j + 0.5), so the pixel of (u, v) is
(floor(v), floor(u))), and written into two sparse maps at the image size:

* depth D_gt (H, W) float32: the camera z of the point, 0 where no point landed;
* semantics S_gt (H, W) uint8: the point's Occ3D class (raw lidarseg index through the
  32 -> 17 merge LUT), 255 where no point landed.

Unlike RenderOcc, which lets later points overwrite earlier ones, several points that
fall into one pixel are resolved with a z-buffer: the NEAREST point (smallest camera z)
wins, because that is the surface the camera sees. Vectorised: sort the points by
(pixel, depth) with ``np.lexsort`` and keep the first of each pixel run. Equal depths
in one pixel keep the point that comes first in the input (lexsort is stable).
The result is piecewise: a point moves to another pixel when u or v crosses an
integer, and the winner of a pixel changes when two depths cross. Nothing here is
differentiated; these are targets.

Dropped points: z <= ``min_depth`` (behind or too close to the camera) and the raw
classes "noise" and "vehicle.ego" (not a surface of the scene).

Optional aggregation (``aggregate=a``): static "stuff" points (classes 11..16:
driveable_surface ... vegetation) of the a keyframes before and after are moved through
the global poses into the current ego frame and added; this densifies the road. It can
put road points behind a moving object into pixels where the current sweep has no
object point, so it is off by default.

Shapes: points (P, 3), classes (P,), depth/semantics (H, W) per camera, (V, H, W) per
sample with V = 6 in CAMERA_NAMES order.
"""

from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np

from ..core.checks import check_array, check_shape
from . import pmath
from .classes import NUM_OCC3D_CLASSES
from .nuscenes_tables import NuScenesDB
from .npzio import savez_deterministic
from .pointcloud import read_lidar_bin, read_lidarseg_bin
from .recording import CAMERA_NAMES
from .transforms import apply_transform, compose, invert_transform

__all__ = ["NO_LABEL", "STATIC_CLASSES", "Labels2D", "project_to_camera", "scale_intrinsics",
           "labels_for_sample", "precompute_labels2d", "labels2d_path", "load_labels2d",
           "labels2d_dir", "labelled_keyframe_points"]

NO_LABEL = 255
STATIC_CLASSES = (11, 12, 13, 14, 15, 16)
_DROP_RAW_NAMES = ("noise", "vehicle.ego")


class Labels2D(NamedTuple):
    depth: np.ndarray       # (V, H, W) float32, 0 = no label
    semantics: np.ndarray   # (V, H, W) uint8, 255 = no label


def scale_intrinsics(K: np.ndarray, from_hw: tuple, to_hw: tuple) -> np.ndarray:
    """K for an image resized from ``from_hw`` to ``to_hw`` (H, W).

    With pixel centres at i + 0.5, resizing by s maps continuous image coordinates
    u -> s u exactly, so fx, cx scale by s_x = W'/W and fy, cy by s_y = H'/H (no 0.5
    shift). The skew K[0, 1] scales with s_x.
    """
    K = np.asarray(K, dtype=np.float64)
    check_array("K", K, (3, 3))
    sy, sx = to_hw[0] / from_hw[0], to_hw[1] / from_hw[1]
    return K * np.array([[sx], [sy], [1.0]])    # diag(sx, sy, 1) K: one product per entry


def project_to_camera(points_ego: np.ndarray, classes: np.ndarray, cam_to_ego: np.ndarray,
                      K: np.ndarray, hw: tuple, min_depth: float = 0.1):
    """Z-buffered projection of labelled ego-frame points into one camera.

    points_ego (P, 3) float, classes (P,) uint8 Occ3D classes, cam_to_ego (4, 4), K (3, 3),
    hw = (H, W). Returns (depth (H, W) float32, semantics (H, W) uint8).
    """
    dims = check_array("points_ego", points_ego, ("P", 3))
    check_shape("classes", classes, ("P",), dims)
    check_array("K", np.asarray(K, dtype=np.float64), (3, 3))
    H, W = int(hw[0]), int(hw[1])
    depth = np.zeros((H, W), np.float32)
    sem = np.full((H, W), NO_LABEL, np.uint8)
    if points_ego.shape[0] == 0:
        return depth, sem
    p_cam = apply_transform(invert_transform(cam_to_ego), points_ego)
    z = p_cam[:, 2]
    front = z > min_depth
    p_cam, z, cls = p_cam[front], z[front], np.asarray(classes)[front]
    uvw = pmath.rotate_rows(p_cam, K)          # no BLAS: the same bits on every CPU
    u, v = uvw[:, 0] / uvw[:, 2], uvw[:, 1] / uvw[:, 2]
    col, row = np.floor(u), np.floor(v)
    inside = (col >= 0) & (col < W) & (row >= 0) & (row < H)
    pix = (row[inside] * W + col[inside]).astype(np.int64)
    z, cls = z[inside], cls[inside]
    order = np.lexsort((z, pix))                 # primary: pixel, secondary: depth
    pix_s = pix[order]
    first = np.ones(pix_s.shape[0], bool)
    first[1:] = pix_s[1:] != pix_s[:-1]          # the nearest point of each pixel run
    win = order[first]
    depth.ravel()[pix[win]] = z[win]
    sem.ravel()[pix[win]] = cls[win]
    return depth, sem


def _class_tables(db: NuScenesDB):
    """(raw lidarseg index -> Occ3D class LUT, raw indices that are dropped)."""
    drop = np.array([c.index for c in db.tables["category"] if c.name in _DROP_RAW_NAMES],
                    dtype=np.int64)
    return db.merge_lut(), drop


def labelled_keyframe_points(db: NuScenesDB, sample_token: str):
    """The LIDAR_TOP keyframe's points in its ego frame (P, 3) and their Occ3D classes (P,)."""
    lut, drop = _class_tables(db)
    xyz, cls, _ = _keyframe_points(db, sample_token, lut, drop)
    return xyz, cls


def _keyframe_points(db: NuScenesDB, sample_token: str, lut: np.ndarray, drop_raw: np.ndarray):
    """(points in the LiDAR keyframe's ego frame (P, 3), Occ3D classes (P,), lidar sd)."""
    sd = db.sample_data_for(sample_token, "LIDAR_TOP")
    pts = read_lidar_bin(db.path(sd))
    raw = read_lidarseg_bin(db.lidarseg_path(sd.token), num_points=pts.shape[0])
    if raw.size and int(raw.max()) >= lut.shape[0]:
        raise ValueError(f"{db.lidarseg_path(sd.token)}: raw index {int(raw.max())} is not in "
                         f"category.json (which has {lut.shape[0]} indices)")
    keep = ~np.isin(raw, drop_raw)
    xyz = apply_transform(db.sensor_to_ego(sd), pts[keep])
    return xyz, lut[raw[keep]], sd


def labels_for_sample(db: NuScenesDB, sample_token: str, hw: tuple | None = None,
                      aggregate: int = 0, min_depth: float = 0.1,
                      cameras=CAMERA_NAMES) -> Labels2D:
    """2D labels of one sample for the 6 cameras, at ``hw`` (default: stored image size).

    The points come from the LIDAR_TOP keyframe (its ego frame is the reference); each
    camera's own ego pose is used to move them into that camera, so real nuScenes data
    (cameras a few ms off the LiDAR) is handled exactly.
    """
    lut, drop = _class_tables(db)
    xyz, cls, lid_sd = _keyframe_points(db, sample_token, lut, drop)
    if aggregate:
        xyz, cls = _add_static_neighbours(db, sample_token, lid_sd, xyz, cls, aggregate, lut, drop)
    lidar_ego_to_global = db.ego_to_global(lid_sd)
    depths, sems = [], []
    for ch in cameras:
        sd = db.sample_data_for(sample_token, ch)
        K = db.camera_intrinsic(sd)
        stored = (sd.height, sd.width)
        out_hw = stored if hw is None else tuple(hw)
        if out_hw != stored:
            K = scale_intrinsics(K, stored, out_hw)
        # camera -> (its ego) -> global -> (LiDAR keyframe's ego): the points' frame
        cam_to_lidar_ego = compose(invert_transform(lidar_ego_to_global), db.ego_to_global(sd),
                                   db.sensor_to_ego(sd))
        d, s = project_to_camera(xyz, cls, cam_to_lidar_ego, K, out_hw, min_depth)
        depths.append(d)
        sems.append(s)
    return Labels2D(np.stack(depths), np.stack(sems))


def _add_static_neighbours(db, sample_token, lid_sd, xyz, cls, radius, lut, drop):
    sample = db.get("sample", sample_token)
    samples = db.scene_samples(sample.scene_token)
    k = [s.token for s in samples].index(sample_token)
    to_current = invert_transform(db.ego_to_global(lid_sd))
    xs, cs = [xyz], [cls]
    for j in range(max(0, k - radius), min(len(samples), k + radius + 1)):
        if j == k:
            continue
        pts_j, cls_j, sd_j = _keyframe_points(db, samples[j].token, lut, drop)
        static = np.isin(cls_j, STATIC_CLASSES)
        xs.append(apply_transform(compose(to_current, db.ego_to_global(sd_j)), pts_j[static]))
        cs.append(cls_j[static])
    return np.concatenate(xs), np.concatenate(cs)


def labels2d_dir(root, hw: tuple) -> str:
    return os.path.join(os.fspath(root), "labels2d", f"{int(hw[0])}x{int(hw[1])}")


def labels2d_path(root, hw: tuple, sample_token: str) -> str:
    """``<root>/labels2d/<H>x<W>/<sample_token>.npz`` (keys ``depth``, ``semantics``)."""
    return os.path.join(labels2d_dir(root, hw), sample_token + ".npz")


def precompute_labels2d(root, version: str, hw: tuple, aggregate: int = 0, progress=None,
                        db: NuScenesDB | None = None, scenes=None) -> int:
    """Write the 2D labels of every keyframe at size ``hw`` (of the named ``scenes``, or
    of all scenes); returns the number of samples written."""
    db = db or NuScenesDB(root, version)
    chosen = db.scenes if scenes is None else [db.scene_by_name(n) for n in scenes]
    n = 0
    for scene in chosen:
        for s in db.scene_samples(scene.token):
            lab = labels_for_sample(db, s.token, hw, aggregate=aggregate)
            savez_deterministic(labels2d_path(root, hw, s.token), atomic=True,
                                depth=lab.depth, semantics=lab.semantics)
            n += 1
            if progress:
                progress()
    return n


def load_labels2d(root, hw: tuple, sample_token: str, num_cameras: int = 6) -> Labels2D:
    """Read cached labels; errors name the file and what is wrong."""
    path = labels2d_path(root, hw, sample_token)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"2D labels not found: {path} (run `rwref data labels2d` or "
                                f"let the dataset compute them on the fly)")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("depth", "semantics") if k not in z.files]
            if missing:
                raise ValueError(f"{path}: missing array '{missing[0]}'")
            depth, sem = z["depth"], z["semantics"]
    except ValueError:
        raise
    except Exception as e:    # a truncated or broken zip, a pickled member, a bad header
        raise ValueError(f"{path}: not a readable 2D-label file ({type(e).__name__}: {e}); "
                         f"rebuild the cache with `rwref data labels2d`") from None
    want = (num_cameras, int(hw[0]), int(hw[1]))
    for name, arr, dt in (("depth", depth, np.float32), ("semantics", sem, np.uint8)):
        if arr.shape != want or arr.dtype != dt:
            raise ValueError(f"{path}: array '{name}' is {arr.dtype}{arr.shape}, expected "
                             f"{np.dtype(dt)}{want}")
    if not np.isfinite(depth).all() or (depth < 0).any():
        raise ValueError(f"{path}: depth holds NaN, inf or negative values (0 means no label)")
    bad = (sem != NO_LABEL) & (sem >= NUM_OCC3D_CLASSES - 1)
    if bad.any():
        raise ValueError(f"{path}: semantics holds classes >= 17 (free is never a LiDAR label)")
    return Labels2D(depth, sem)
