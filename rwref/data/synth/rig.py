"""The nuScenes sensor rig: six cameras and LIDAR_TOP, as sensor->ego transforms.

Cameras (approximate nuScenes calibrated_sensor values; the ego origin is on
the ground below the rear axle, x forward, y left, z up):

    name              position (m)          yaw    focal @1600x900
    CAM_FRONT         ( 1.70,  0.02, 1.51)     0     1266
    CAM_FRONT_RIGHT   ( 1.55, -0.49, 1.50)   -55     1266
    CAM_BACK_RIGHT    ( 1.03, -0.48, 1.57)  -110     1266
    CAM_BACK          ( 0.03,  0.00, 1.58)   180      809  (the wide one)
    CAM_BACK_LEFT     ( 1.04,  0.48, 1.56)   110     1266
    CAM_FRONT_LEFT    ( 1.52,  0.49, 1.51)    55     1266

The cameras are level (no pitch, no roll). The camera frame is OpenCV: x right,
y down, z forward, so cam_to_ego has the columns x = (sin yaw, -cos yaw, 0),
y = (0, 0, -1), z = (cos yaw, sin yaw, 0).

Intrinsics at the preset's image size W x H: resize the 1600 x 900 image by
s = W / 1600 and crop (H_s - H) rows off the top (as BEVDet/RenderOcc do at test
time), i.e. f' = s f, cx' = s cx, cy' = s cy - (900 s - H). If the preset is
taller than 16:9, resize by s = H / 900 and crop the sides equally instead.

LIDAR_TOP sits at (0.94, 0.00, 1.84) and, as in nuScenes, is rotated by -90
degrees about z: its x axis points to the ego's right and its y axis forward.
Its 32 beams span -30.67 .. +10.67 degrees of elevation (Velodyne HDL-32E).
The ring index counts beams from the lowest (0) to the highest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import pmath
from ..recording import CAMERA_NAMES
from ..table_precision import as_written_matrix, as_written_pose

__all__ = ["CameraSpec", "camera_rig", "scaled_intrinsics", "pixel_ray_dirs", "LIDAR_TO_EGO",
           "lidar_ray_dirs", "lidar_elevations_deg", "camera_rotation", "LIDAR_MAX_RANGE"]

_NUSCENES_CAMERAS = {
    # name: (position in ego, yaw deg, f, cx, cy) at 1600 x 900
    "CAM_FRONT": ((1.70, 0.02, 1.51), 0.0, 1266.4, 816.3, 491.5),
    "CAM_FRONT_RIGHT": ((1.55, -0.49, 1.50), -55.0, 1260.5, 807.9, 495.3),
    "CAM_BACK_RIGHT": ((1.03, -0.48, 1.57), -110.0, 1259.5, 807.3, 501.2),
    "CAM_BACK": ((0.03, 0.00, 1.58), 180.0, 809.2, 829.2, 481.8),
    "CAM_BACK_LEFT": ((1.04, 0.48, 1.56), 110.0, 1256.7, 817.8, 451.9),
    "CAM_FRONT_LEFT": ((1.52, 0.49, 1.51), 55.0, 1272.6, 826.6, 479.8),
}
_FULL_W, _FULL_H = 1600, 900

LIDAR_MAX_RANGE = 70.0
# As the calibrated_sensor table holds it (its quaternion at 8 digits: 1e-9 off the exact
# quarter turn), so that the points a reader maps to the ego frame are the generator's.
LIDAR_TO_EGO = as_written_pose(np.array([[0.0, 1.0, 0.0, 0.943],      # sensor y -> ego x (forward)
                                         [-1.0, 0.0, 0.0, 0.0],       # sensor x -> ego -y (right)
                                         [0.0, 0.0, 1.0, 1.84],
                                         [0.0, 0.0, 0.0, 1.0]]))


@dataclass(frozen=True)
class CameraSpec:
    name: str
    K: np.ndarray            # (3, 3) at width x height
    cam_to_ego: np.ndarray   # (4, 4)
    width: int
    height: int

    @property
    def half_fov_x(self) -> float:
        """Largest horizontal angle (rad) between the optical axis and a pixel ray."""
        fx, cx = self.K[0, 0], self.K[0, 2]
        return float(max(pmath.arctan(cx / fx), pmath.arctan((self.width - cx) / fx)))


def camera_rotation(yaw: float) -> np.ndarray:
    """cam_to_ego rotation (3, 3) of a level camera looking along ``yaw`` (rad)."""
    c, s = pmath.cos(yaw), pmath.sin(yaw)
    return np.array([[s, 0.0, c], [-c, 0.0, s], [0.0, -1.0, 0.0]])


def scaled_intrinsics(f: float, cx: float, cy: float, width: int, height: int) -> np.ndarray:
    """K (3, 3) of a 1600 x 900 camera resized and cropped to width x height (see module doc)."""
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width} x {height}")
    if width / height <= _FULL_W / _FULL_H:    # preset no wider than 16:9: fit the height, crop sides
        s = height / _FULL_H
        cx_new, cy_new = s * cx - 0.5 * (_FULL_W * s - width), s * cy
    else:                                       # crop rows off the top
        s = width / _FULL_W
        cx_new, cy_new = s * cx, s * cy - (_FULL_H * s - height)
    return np.array([[s * f, 0.0, cx_new], [0.0, s * f, cy_new], [0.0, 0.0, 1.0]])


def camera_rig(width: int, height: int) -> list:
    """The six CameraSpec in CAMERA_NAMES order for images of width x height."""
    rig = []
    for name in CAMERA_NAMES:
        pos, yaw_deg, f, cx, cy = _NUSCENES_CAMERAS[name]
        T = np.eye(4)
        T[:3, :3] = camera_rotation(np.deg2rad(yaw_deg))
        T[:3, 3] = pos
        # K and the pose as the tables hold them (8 digits), so readers rebuild these exactly
        rig.append(CameraSpec(name, as_written_matrix(scaled_intrinsics(f, cx, cy, width, height)),
                              as_written_pose(T), width, height))
    return rig


def pixel_ray_dirs(K: np.ndarray, width: int, height: int, supersample: int = 1) -> np.ndarray:
    """Unit ray directions in the camera frame, (height*ss, width*ss, 3).

    Pixel centres are at (j + 0.5, i + 0.5) (DESIGN.md §4); with ``supersample``
    ss > 1 each pixel is split into ss x ss sub-pixels, each ray through a
    sub-pixel centre. Direction = K^-1 (u, v, 1), normalised.
    """
    ss = int(supersample)
    u = (np.arange(width * ss) + 0.5) / ss
    v = (np.arange(height * ss) + 0.5) / ss
    uu, vv = np.meshgrid(u, v)
    x = (uu - K[0, 2]) / K[0, 0]
    y = (vv - K[1, 2]) / K[1, 1]
    d = np.stack([x, y, np.ones_like(x)], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def lidar_elevations_deg(beams: int) -> np.ndarray:
    """Beam elevations (deg), lowest first: HDL-32E spacing for 32 beams."""
    if beams < 1:
        raise ValueError(f"lidar beams must be >= 1, got {beams}")
    return np.linspace(-30.67, 10.67, beams)


def lidar_ray_dirs(beams: int, azimuth_steps: int):
    """Unit directions (A*B, 3) in the LIDAR_TOP frame and their ring index (A*B,).

    Ordered azimuth-major (one firing of all beams per azimuth, as the sensor
    spins); azimuth k is 2 pi k / A from the sensor's x axis, counter-clockwise.
    """
    el = np.deg2rad(lidar_elevations_deg(beams))
    az = 2 * np.pi * np.arange(azimuth_steps) / azimuth_steps
    A, E = np.meshgrid(az, el, indexing="ij")
    d = np.stack([pmath.cos(E) * pmath.cos(A), pmath.cos(E) * pmath.sin(A), pmath.sin(E)], axis=-1).reshape(-1, 3)
    ring = np.tile(np.arange(beams), azimuth_steps)
    return d, ring
