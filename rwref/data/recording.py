"""In-memory recording of one synthetic scene: the contract between the
synthetic world (``rwref.data.synth``) and the format writers (``rwref.data.writers``).

All poses are 4x4 float64 rigid transforms. Frames:
  * global: the world (x east-ish, z up)
  * ego: x forward, y left, z up, origin at the rear-axle centre on the ground
  * camera: OpenCV (x right, y down, z forward)
  * lidar: the LIDAR_TOP sensor frame; we store its sensor->ego transform
    and the points in that sensor frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["CameraFrame", "LidarFrame", "AgentState", "Keyframe", "SceneRecording", "CAMERA_NAMES"]

CAMERA_NAMES = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK",
                "CAM_BACK_LEFT", "CAM_FRONT_LEFT")


@dataclass
class CameraFrame:
    name: str                    # one of CAMERA_NAMES
    image: np.ndarray            # (H, W, 3) uint8 RGB
    K: np.ndarray                # (3, 3) intrinsics at this image size
    cam_to_ego: np.ndarray       # (4, 4) sensor -> ego (calibrated_sensor)
    dense_depth: np.ndarray      # (H, W) float32 camera z of the first hit, 0 where no hit (sky)
    dense_semantics: np.ndarray  # (H, W) uint8 Occ3D class of the first hit, 17 for sky


@dataclass
class LidarFrame:
    points: np.ndarray           # (P, 5) float32 x, y, z, intensity, ring index (sensor frame)
    labels: np.ndarray           # (P,) uint8 raw lidarseg index (category.json)
    lidar_to_ego: np.ndarray     # (4, 4) sensor -> ego


@dataclass
class AgentState:
    instance_id: int             # stable across the scene
    category: str                # nuScenes category name, e.g. "vehicle.car"
    center: np.ndarray           # (3,) global box centre
    size: np.ndarray             # (3,) nuScenes order: width, length, height (m)
    yaw: float                   # heading about global z (rad)
    velocity: np.ndarray         # (2,) global (vx, vy) m/s
    num_lidar_pts: int = 0


@dataclass
class Keyframe:
    timestamp_us: int
    ego_to_global: np.ndarray    # (4, 4) ego_pose at this keyframe
    cameras: list                # list[CameraFrame], in CAMERA_NAMES order
    lidar: LidarFrame
    agents: list                 # list[AgentState]
    occ_semantics: np.ndarray    # (200, 200, 16) uint8 Occ3D classes, ego frame, 17 = free
    occ_mask_lidar: np.ndarray   # (200, 200, 16) uint8 0/1
    occ_mask_camera: np.ndarray  # (200, 200, 16) uint8 0/1


@dataclass
class SceneRecording:
    name: str                    # e.g. "scene-0001"
    description: str
    location: str                # log location, e.g. "synth-town"
    keyframes: list = field(default_factory=list)   # list[Keyframe] at 2 Hz
