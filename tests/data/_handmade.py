"""Small hand-made SceneRecordings for the data-format tests.

The world is deliberately simple so that every number can be predicted: the ego drives
with constant speed and yaw rate (x = v/w sin(wt), y = v/w (1 - cos(wt)), yaw = wt, or a
straight line when w = 0), six cameras look out at the nuScenes yaw angles, the LiDAR
points are random, and the occupancy grids are a road layer plus random voxels.
"""

from __future__ import annotations

import numpy as np

from rwref.config import DataConfig, ImageConfig, get_preset
from rwref.data.classes import lidarseg_index
from rwref.data.recording import (CAMERA_NAMES, AgentState, CameraFrame, Keyframe, LidarFrame,
                                  SceneRecording)
from rwref.data.transforms import make_transform, quat_to_rotmat, quat_from_yaw

CAMERA_YAWS_DEG = {"CAM_FRONT": 0.0, "CAM_FRONT_RIGHT": -55.0, "CAM_BACK_RIGHT": -110.0,
                   "CAM_BACK": 180.0, "CAM_BACK_LEFT": 110.0, "CAM_FRONT_LEFT": 55.0}
HW = (9, 16)
T0_US = 1_533_000_000_000_000
DT_US = 500_000
RAW_CHOICES = np.array([lidarseg_index(n) for n in
                        ("vehicle.car", "flat.driveable_surface", "static.manmade",
                         "static.vegetation", "noise", "vehicle.ego", "human.pedestrian.adult")])


# The tables hold 8 significant digits (rwref/data/table_precision.py). What a test reads
# back from them can differ from the recording's own floats by the storage precision:
# a coordinate of 100-999 m is stored to 5e-6 m, so a difference of two stored positions
# (a step displacement) is good to 2 x 5e-6 per axis; a quaternion component in
# [0.1, 1) is stored to 5e-9, so a heading from it to 2 (|dw| + |dz|) <= 2e-8 rad.
TABLE_DISPLACEMENT_ATOL = 2e-5
TABLE_HEADING_ATOL = 3e-8


def handmade_preset(hw=HW, history=2, future=1):
    """The smoke grid (1.6 m) with a tiny image size and short windows."""
    return get_preset("smoke", images=ImageConfig(height=hw[0], width=hw[1]),
                      data=DataConfig(num_scenes=2, keyframes_per_scene=4, val_scenes=1, test_scenes=0,
                                      history=history, future=future))


def camera_to_ego(yaw_deg: float, height: float = 1.5) -> np.ndarray:
    """OpenCV camera (x right, y down, z forward) looking along ego yaw ``yaw_deg``."""
    a = np.deg2rad(yaw_deg)
    fwd = np.array([np.cos(a), np.sin(a), 0.0])
    right = np.array([np.sin(a), -np.cos(a), 0.0])
    down = np.array([0.0, 0.0, -1.0])
    return make_transform(np.stack([right, down, fwd], axis=1), [1.5, 0.0, height])


def intrinsics(hw=HW) -> np.ndarray:
    H, W = hw
    return np.array([[W / 2.0, 0, W / 2.0], [0, W / 2.0, H / 2.0], [0, 0, 1.0]])


def ego_pose(t: float, speed: float, yaw_rate: float, start=(100.0, 200.0, 0.0),
             start_yaw: float = 0.3) -> np.ndarray:
    """Constant speed/yaw-rate motion from ``start`` heading ``start_yaw``; pose at t (s)."""
    if abs(yaw_rate) < 1e-12:
        lx, ly = speed * t, 0.0
    else:
        lx = speed / yaw_rate * np.sin(yaw_rate * t)
        ly = speed / yaw_rate * (1 - np.cos(yaw_rate * t))
    c, s = np.cos(start_yaw), np.sin(start_yaw)
    pos = np.array([start[0] + c * lx - s * ly, start[1] + s * lx + c * ly, start[2]])
    return make_transform(quat_to_rotmat(quat_from_yaw(start_yaw + yaw_rate * t)), pos)


def make_recording(name: str, n_keyframes: int, rng: np.random.Generator, hw=HW,
                   n_points: int = 300, speed: float = 5.0, yaw_rate: float = 0.0,
                   location: str = "synth-town") -> SceneRecording:
    keyframes = []
    lidar_to_ego = make_transform(quat_to_rotmat(quat_from_yaw(-np.pi / 2)), [0.9, 0.0, 1.8])
    for k in range(n_keyframes):
        t = k * DT_US / 1e6
        E = ego_pose(t, speed, yaw_rate)
        cams = []
        for ch in CAMERA_NAMES:
            img = rng.integers(0, 256, size=(*hw, 3), dtype=np.uint8)
            img = np.repeat(np.repeat(img[::3, ::4], 3, axis=0), 4, axis=1)[:hw[0], :hw[1]]
            cams.append(CameraFrame(name=ch, image=np.ascontiguousarray(img), K=intrinsics(hw),
                                    cam_to_ego=camera_to_ego(CAMERA_YAWS_DEG[ch]),
                                    dense_depth=np.zeros(hw, np.float32),
                                    dense_semantics=np.full(hw, 17, np.uint8)))
        xyz = rng.uniform([-30, -30, -2], [30, 30, 3], size=(n_points, 3))
        pts = np.concatenate([xyz, rng.uniform(0, 100, (n_points, 1)),
                              rng.integers(0, 32, (n_points, 1))], axis=1).astype(np.float32)
        labels = rng.choice(RAW_CHOICES, size=n_points).astype(np.uint8)
        agents = [AgentState(instance_id=1, category="vehicle.car",
                             center=E[:3, 3] + np.array([5.0, 3.0, 0.8]), size=np.array([1.9, 4.5, 1.6]),
                             yaw=0.3 + 0.1 * k, velocity=np.array([4.0, 0.0]), num_lidar_pts=10 + k)]
        if k >= 1:  # an instance that appears later: tests the prev/next chain
            agents.append(AgentState(instance_id=7, category="human.pedestrian.adult",
                                     center=E[:3, 3] + np.array([-3.0, -2.0, 0.9]),
                                     size=np.array([0.6, 0.7, 1.8]), yaw=-1.0,
                                     velocity=np.array([0.0, 0.0]), num_lidar_pts=3))
        agents.append(AgentState(instance_id=3, category="movable_object.barrier",
                                 center=np.array([120.0, 205.0, 0.5]), size=np.array([2.0, 0.4, 1.0]),
                                 yaw=0.0, velocity=np.zeros(2), num_lidar_pts=0))
        # mostly free, a road layer and a sprinkle of random classes (compresses fast)
        sem = np.full((200, 200, 16), 17, np.uint8)
        sem[:, :, 2] = 11
        spots = rng.integers(0, [200, 200, 16], size=(3000, 3))
        sem[tuple(spots.T)] = rng.integers(0, 17, 3000)
        mask_cam = np.zeros(sem.shape, np.uint8)
        mask_cam[rng.integers(0, 100):, :, :8] = 1
        keyframes.append(Keyframe(
            timestamp_us=T0_US + k * DT_US, ego_to_global=E, cameras=cams,
            lidar=LidarFrame(points=pts, labels=labels, lidar_to_ego=lidar_to_ego),
            agents=agents, occ_semantics=sem,
            occ_mask_lidar=(sem != 17).astype(np.uint8), occ_mask_camera=mask_cam))
    return SceneRecording(name=name, description=f"hand-made {name}", location=location,
                          keyframes=keyframes)


def make_recordings(seed: int = 0, n_scenes: int = 2, n_keyframes: int = 4, **kw):
    rng = np.random.default_rng(seed)
    return [make_recording(f"scene-{i + 1:04d}", n_keyframes, rng, yaw_rate=0.2 * i, **kw)
            for i in range(n_scenes)]
