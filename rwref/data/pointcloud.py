"""LiDAR point clouds (``.pcd.bin``) and nuScenes-lidarseg labels (``_lidarseg.bin``).

Formats (DESIGN.md §4 "Data and labels", identical to the nuScenes release):

* ``samples/LIDAR_TOP/*.pcd.bin``: raw little-endian float32, 5 numbers per point
  ``(x, y, z, intensity, ring index)`` in the LIDAR_TOP sensor frame, no header.
  So the file size must be a multiple of 5 * 4 = 20 bytes.
* ``lidarseg/<version>/<sample_data_token>_lidarseg.bin``: raw uint8, one raw lidarseg
  class index (``category.json``'s ``index``) per point, in the same order as the
  points. So its size must equal the point count.

Shapes: points (P, 5) float32, labels (P,) uint8.
"""

from __future__ import annotations

import os

import numpy as np

from ..core.atomic import atomic_path
from ..core.checks import check_finite, check_shape

__all__ = ["POINT_DIM", "read_lidar_bin", "write_lidar_bin", "read_lidarseg_bin",
           "write_lidarseg_bin", "read_labelled_points"]

POINT_DIM = 5
_BYTES_PER_POINT = POINT_DIM * 4


def _require_file(path, what: str) -> str:
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{what} file not found: {path}")
    return path


def read_lidar_bin(path) -> np.ndarray:
    """Read a ``.pcd.bin`` file -> (P, 5) float32."""
    path = _require_file(path, "LiDAR .pcd.bin")
    size = os.path.getsize(path)
    if size % _BYTES_PER_POINT != 0:
        raise ValueError(f"{path}: size {size} bytes is not a multiple of {_BYTES_PER_POINT} "
                         f"(float32 x {POINT_DIM} per point); the file is truncated or not a "
                         f"nuScenes LiDAR point cloud")
    pts = np.fromfile(path, dtype="<f4").reshape(-1, POINT_DIM)
    if not np.isfinite(pts).all():
        bad = int(np.flatnonzero(~np.isfinite(pts).all(axis=1))[0])
        raise ValueError(f"{path}: point {bad} holds NaN or inf ({pts[bad].tolist()})")
    return pts.astype(np.float32, copy=False)


def write_lidar_bin(path, points: np.ndarray, atomic: bool = True) -> None:
    """Write (P, 5) points as float32 to ``path``."""
    check_shape("points", points, (None, POINT_DIM))
    if points.dtype.kind != "f":
        raise TypeError(f"points: expected a float array, got {points.dtype}")
    check_finite("points", points)
    data = np.ascontiguousarray(points, dtype="<f4").tobytes()
    _write_bytes(path, data, atomic)


def read_lidarseg_bin(path, num_points: int | None = None) -> np.ndarray:
    """Read a lidarseg ``.bin`` -> (P,) uint8; check P against ``num_points`` if given."""
    path = _require_file(path, "lidarseg .bin")
    labels = np.fromfile(path, dtype=np.uint8)
    if num_points is not None and labels.shape[0] != num_points:
        raise ValueError(f"{path}: holds {labels.shape[0]} labels but the point cloud has "
                         f"{num_points} points; label and point files do not belong together")
    return labels


def write_lidarseg_bin(path, labels: np.ndarray, num_points: int | None = None,
                       atomic: bool = True) -> None:
    """Write (P,) raw lidarseg indices as uint8."""
    check_shape("labels", labels, (None,))
    if labels.dtype.kind not in "iu":
        raise TypeError(f"labels: expected an integer array, got {labels.dtype}")
    if labels.size and (labels.min() < 0 or labels.max() > 255):
        raise ValueError("labels: lidarseg indices must lie in [0, 255]")
    if num_points is not None and labels.shape[0] != num_points:
        raise ValueError(f"labels: {labels.shape[0]} labels for {num_points} points")
    _write_bytes(path, np.ascontiguousarray(labels, dtype=np.uint8).tobytes(), atomic)


def read_labelled_points(points_path, labels_path) -> tuple[np.ndarray, np.ndarray]:
    """Both files of one LiDAR keyframe; the point counts must agree."""
    pts = read_lidar_bin(points_path)
    labels = read_lidarseg_bin(labels_path, num_points=pts.shape[0])
    return pts, labels


def _write_bytes(path, data: bytes, atomic: bool) -> None:
    if atomic:
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                f.write(data)
    else:
        os.makedirs(os.path.dirname(os.path.abspath(os.fspath(path))), exist_ok=True)
        with open(path, "wb") as f:
            f.write(data)
