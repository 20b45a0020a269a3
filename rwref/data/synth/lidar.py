"""The LIDAR_TOP scan: one instantaneous sweep of B beams x A azimuths.

Every ray starts at the sensor centre (``rig.LIDAR_TO_EGO``) and is cast up to
``LIDAR_MAX_RANGE`` (70 m). Rays that hit nothing (sky) or hit closer than
``MIN_RANGE`` return no point. A point is stored in the LIDAR_TOP sensor frame
as nuScenes does: (x, y, z, intensity, ring) float32, with the raw lidarseg
class as its label (uint8). The whole sweep is taken at the keyframe instant
(no motion distortion), so points, cameras and boxes agree exactly.

Intensity (0..255, like nuScenes) = 255 * reflectivity(class) * (0.3 + 0.7 |cos i|),
with i the angle of incidence; painted road markings are brighter. There is no
range noise: points lie exactly on the surfaces.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .. import pmath
from .primitives import PrimitiveSet
from .raycast import RayHits, cast_rays
from .rig import LIDAR_MAX_RANGE, LIDAR_TO_EGO, lidar_ray_dirs

__all__ = ["LidarScan", "scan_lidar", "REFLECTIVITY", "MIN_RANGE"]

MIN_RANGE = 1.0

# Reflectivity per raw lidarseg index (default 0.2); retro-reflective cones and barriers are bright.
REFLECTIVITY = np.full(32, 0.2)
for _raw, _r in ((24, 0.08), (25, 0.10), (26, 0.14), (27, 0.07), (28, 0.18), (30, 0.12),
                 (9, 0.55), (12, 0.85), (17, 0.30), (23, 0.30), (16, 0.30), (14, 0.25),
                 (21, 0.25), (2, 0.15)):
    REFLECTIVITY[_raw] = _r


class LidarScan(NamedTuple):
    points: np.ndarray      # (P, 5) float32 x, y, z, intensity, ring (sensor frame)
    labels: np.ndarray      # (P,) uint8 raw lidarseg index
    inst: np.ndarray        # (P,) int64 instance id of the hit agent, -1 for scenery
    ego_points: np.ndarray  # (P, 3) float64 the points in the ego frame
    hits: RayHits           # every ray, returned or not (for the masks)
    origin_ego: np.ndarray  # (3,) sensor centre in the ego frame
    dirs_ego: np.ndarray    # (A*B, 3) ray directions in the ego frame


def scan_lidar(ego_to_global: np.ndarray, prims: PrimitiveSet, beams: int, azimuth_steps: int,
               paint_fn=None, backend: str = "auto") -> LidarScan:
    """Cast the B x A rays of LIDAR_TOP at the ego pose and collect the returns."""
    if ego_to_global.shape != (4, 4):
        raise ValueError(f"ego_to_global: expected (4, 4), got {ego_to_global.shape}")
    d_sensor, ring = lidar_ray_dirs(beams, azimuth_steps)
    d_ego = pmath.rotate_rows(d_sensor, LIDAR_TO_EGO[:3, :3])
    origin_ego = LIDAR_TO_EGO[:3, 3].copy()
    sensor_to_global = pmath.compose(ego_to_global, LIDAR_TO_EGO)
    dirs = pmath.rotate_rows(d_sensor, sensor_to_global[:3, :3])
    origin = sensor_to_global[:3, 3]
    nearby = prims.cull_disc(origin[:2], LIDAR_MAX_RANGE)    # exact: nothing further is reachable
    hits = cast_rays(np.broadcast_to(origin, dirs.shape), dirs, nearby, t_max=LIDAR_MAX_RANGE,
                     backend=backend)
    keep = hits.hit & (hits.t >= MIN_RANGE)
    t = hits.t[keep]
    xyz = t[:, None] * d_sensor[keep]
    cos_i = np.abs((hits.normal[keep] * dirs[keep]).sum(axis=1))
    intensity = 255.0 * REFLECTIVITY[hits.raw[keep]] * (0.3 + 0.7 * cos_i)
    if paint_fn is not None:
        g = origin[None, :] + t[:, None] * dirs[keep]
        road = hits.raw[keep] == 24
        bright = np.zeros(len(t), dtype=bool)
        bright[road] = paint_fn(g[road, 0], g[road, 1])
        intensity[bright] = np.minimum(255.0, intensity[bright] * 4.0)
    points = np.concatenate([xyz, intensity[:, None], ring[keep, None]], axis=1).astype(np.float32)
    ego_points = origin_ego + t[:, None] * d_ego[keep]
    return LidarScan(points, hits.raw[keep].copy(), hits.inst[keep].copy(), ego_points, hits,
                     origin_ego, d_ego)
