"""Rigid-body helpers: (w, x, y, z) quaternions, 3x3 rotations, 4x4 transforms.

These are the geometry conventions of DESIGN.md §4 "Geometry" and "Data and labels":

* a quaternion is ``(w, x, y, z)`` (scalar first), as in nuScenes' ``rotation`` fields and
  in pyquaternion. It is normalised before use, so ``(2, 0, 0, 0)`` is the identity.
* a pose is a row-major 4x4 matrix ``T = [[R, t], [0, 0, 0, 1]]`` that maps points of the
  *source* frame into the *target* frame: ``p_target = R p_source + t``. nuScenes'
  ``calibrated_sensor`` gives sensor->ego and ``ego_pose`` gives ego->global.

Beware of scipy: ``scipy.spatial.transform.Rotation.from_quat(q)`` reads ``q`` as
(x, y, z, w) (scalar LAST) unless you pass ``scalar_first=True`` (scipy >= 1.14).
Feeding it a nuScenes quaternion unchanged silently gives a different rotation,
which is why this module does not use scipy at all.

Nothing here is differentiated, so there are no backward functions; shapes are checked
on entry like everywhere else. Products go through ``rwref.data.pmath`` (term by term,
no BLAS), so poses and points come out with the same bits on every CPU. Shapes: q (..., 4), R (..., 3, 3), T (4, 4), points (P, 3).
"""

from __future__ import annotations

import math

import numpy as np

from ..core.checks import check_array, check_shape
from . import pmath

__all__ = ["quat_to_rotmat", "rotmat_to_quat", "quat_from_yaw", "yaw_from_quat",
           "make_transform", "transform_from_quat", "transform_to_quat", "invert_transform",
           "compose", "apply_transform", "check_rigid"]


_ZERO_ENTRY = 1e-15


def quat_to_rotmat(q) -> np.ndarray:
    """(w, x, y, z) quaternion(s) (..., 4) -> rotation matrices (..., 3, 3), float64.

    The quaternion is normalised first; a zero quaternion is an error (it has no rotation).
    Entries below 1e-15 in magnitude are rounding noise of exact zeros and are set to 0.
    R = [[1-2(y²+z²), 2(xy-wz),   2(xz+wy)],
         [2(xy+wz),   1-2(x²+z²), 2(yz-wx)],
         [2(xz-wy),   2(yz+wx),   1-2(x²+y²)]]
    """
    q = np.asarray(q, dtype=np.float64)
    check_array("q", q, (None,) * (q.ndim - 1) + (4,))
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("q: zero-length quaternion cannot be normalised")
    w, x, y, z = np.moveaxis(q / norm, -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    # A quarter turn's quaternion is irrational (1/sqrt 2), so its matrix comes out with
    # +-2e-16 where the exact entry is 0 (R[1,1] of a -90 deg yaw, say). Those residues
    # would tilt an axis-aligned sensor by 1e-16 and move points that lie exactly on a
    # voxel face to the neighbouring voxel; below 1e-15 an entry is set to 0.
    R[np.abs(R) < _ZERO_ENTRY] = 0.0
    return R


def rotmat_to_quat(R) -> np.ndarray:
    """Rotation matrix (3, 3) -> unit quaternion (4,) (w, x, y, z) with w >= 0.

    q and -q are the same rotation; we return the one with w >= 0 (and, when w == 0,
    the first non-zero component positive) so the writers produce one canonical
    number per rotation. Uses Shepperd's method: pick the largest of the four
    diagonal combinations to divide by, which keeps it accurate near 180 degrees.
    """
    R = np.asarray(R, dtype=np.float64)
    check_array("R", R, (3, 3))
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError("R: not a rotation matrix (R R^T != I or det < 0)")
    m = R
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    cand = np.array([trace, m[0, 0], m[1, 1], m[2, 2]])
    k = int(np.argmax(cand))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s,
                      (m[1, 0] - m[0, 1]) / s])
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s,
                      (m[0, 2] + m[2, 0]) / s])
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s,
                      (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s,
                      (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q = q / math.sqrt(float(pmath.dot_rows(q, q)))   # not np.linalg.norm: BLAS (see pmath)
    nz = np.flatnonzero(np.abs(q) > 1e-12)
    if q[nz[0]] < 0:
        q = -q
    return q + 0.0  # turn -0.0 into 0.0 so JSON output is canonical


def quat_from_yaw(yaw: float) -> np.ndarray:
    """Rotation about +z by ``yaw`` radians (counter-clockwise seen from above).

    ``math`` calls the C library's scalar cos/sin, the same bits on every x86-64 CPU;
    NumPy's float64 ufuncs are CPU-dispatched (see ``rwref/data/pmath.py``).
    """
    half = float(yaw) / 2.0
    return np.array([math.cos(half), 0.0, 0.0, math.sin(half)])


def yaw_from_quat(q) -> float:
    """Heading about +z of a (w, x, y, z) quaternion: atan2(R[1,0], R[0,0]).

    This is the yaw of a yaw-pitch-roll (z-y'-x'') decomposition, the same number as
    pyquaternion's ``yaw_pitch_roll[0]`` that the nuScenes devkit uses. In (-pi, pi].
    """
    R = quat_to_rotmat(q)
    return math.atan2(float(R[1, 0]), float(R[0, 0]))   # C library, as quat_from_yaw


def make_transform(R, t) -> np.ndarray:
    """4x4 from a rotation (3, 3) and a translation (3,)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    check_array("R", R, (3, 3))
    check_array("t", t, (3,))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def transform_from_quat(q, t) -> np.ndarray:
    """4x4 from a nuScenes-style (rotation (w,x,y,z), translation) pair."""
    return make_transform(quat_to_rotmat(q), t)


def transform_to_quat(T) -> tuple[np.ndarray, np.ndarray]:
    """4x4 -> (rotation quaternion (4,) w>=0, translation (3,)): the inverse of the above."""
    check_rigid("T", T)
    T = np.asarray(T, dtype=np.float64)
    return rotmat_to_quat(T[:3, :3]), T[:3, 3].copy()


def check_rigid(name: str, T, atol: float = 1e-6) -> None:
    """Raise ValueError unless ``T`` is a finite 4x4 rigid transform."""
    T = np.asarray(T)
    check_array(name, T.astype(np.float64) if T.dtype.kind in "iu" else T, (4, 4))
    R = T[:3, :3].astype(np.float64)
    if not np.allclose(T[3], [0, 0, 0, 1], atol=atol):
        raise ValueError(f"{name}: last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    if not np.allclose(R @ R.T, np.eye(3), atol=atol) or np.linalg.det(R) < 0:
        raise ValueError(f"{name}: upper-left 3x3 block is not a rotation matrix")


def invert_transform(T) -> np.ndarray:
    """Inverse of a rigid transform: [[R^T, -R^T t], [0, 1]] (exact, no general inverse)."""
    check_rigid("T", T)
    T = np.asarray(T, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -pmath.rotate_rows(t, R.T)
    return out


def compose(*transforms) -> np.ndarray:
    """``compose(A, B, C) = A @ B @ C``: apply C first. E.g. cam->global =
    compose(ego_to_global, cam_to_ego)."""
    if not transforms:
        raise ValueError("compose: need at least one transform")
    out = np.eye(4)
    for i, T in enumerate(transforms):
        T = np.asarray(T, dtype=np.float64)
        check_shape(f"transforms[{i}]", T, (4, 4))
        out = pmath.compose(out, T)
    return out


def apply_transform(T, points) -> np.ndarray:
    """Map points (P, 3) (or (P, >=3): only the first 3 columns) by T: R p + t. float64."""
    T = np.asarray(T, dtype=np.float64)
    check_shape("T", T, (4, 4))
    points = np.asarray(points)
    check_shape("points", points, (None, None))
    if points.shape[1] < 3:
        raise ValueError(f"points: expected at least 3 columns (x, y, z), got shape {points.shape}")
    xyz = points[:, :3].astype(np.float64)
    return pmath.rotate_rows(xyz, T[:3, :3]) + T[:3, 3]
