"""Camera images by ray casting: RGB, dense depth (camera z) and dense semantics.

For every pixel centre (j + 0.5, i + 0.5) one ray d_cam = normalise(K^-1 (u, v, 1))
is cast from the camera centre (``raycast.cast_rays``). Then
* depth = t * d_cam,z, the camera z of the first hit (0 where the ray meets sky);
* semantics = the Occ3D class of the first hit (17 for sky);
* colour = albedo(primitive, pattern, hit point) * light + haze, with
      light = 0.32 + 0.12 n_z  (sky ambient)  +  0.62 max(0, n . L)  (a fixed sun L),
  where n is the surface normal turned towards the camera, and the haze mixes
  in the horizon colour with weight 1 - exp(-t / 300 m). Rays that hit nothing
  get a sky gradient (horizon to zenith by the ray's elevation).
The albedo patterns are keyed on the world position of the hit, so a texture
stays put on its object from frame to frame, and every class has its own look
(windows on buildings, tiles on sidewalks, paint on roads, stripes on
barriers...), which is what lets an image network learn the classes.
There are no shadows.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..classes import FREE
from .primitives import PATTERNS, PrimitiveSet
from .raycast import RayHits, cast_rays
from .rig import CameraSpec, pixel_ray_dirs

__all__ = ["CameraRender", "render_camera", "shade", "value_noise", "SUN_DIR"]

SUN_DIR = np.array([-0.35, 0.45, 0.82]) / np.linalg.norm([-0.35, 0.45, 0.82])
SKY_HORIZON = np.array([0.80, 0.86, 0.92])
SKY_ZENITH = np.array([0.38, 0.58, 0.86])
PAINT = np.array([0.88, 0.88, 0.84])
WINDOW = np.array([0.14, 0.19, 0.28])
_CULL_MARGIN = np.deg2rad(2.0)


class CameraRender(NamedTuple):
    image: np.ndarray       # (H, W, 3) uint8 RGB
    depth: np.ndarray       # (H, W) float32 camera z, 0 where sky
    semantics: np.ndarray   # (H, W) uint8 Occ3D class, 17 where sky
    hits: RayHits           # per pixel (row-major), for tests and debugging


def value_noise(p: np.ndarray, scale: float, salt: int = 0) -> np.ndarray:
    """A hash of the integer cell floor(p / scale) of points p (M, 3), in [0, 1]."""
    cell = np.floor(p / scale).astype(np.int64)
    h = (cell[:, 0] * 73856093) ^ (cell[:, 1] * 19349663) ^ (cell[:, 2] * 83492791) ^ (salt * 2654435761)
    h = (h ^ (h >> 13)) * 1274126177
    h = h ^ (h >> 16)
    return (h & 0xFFFF).astype(np.float64) / 65535.0


def _along_face(p, n):
    """Horizontal coordinate along a vertical face (the tangent (-n_y, n_x) dotted with p)."""
    t = np.stack([-n[:, 1], n[:, 0]], axis=1)
    norm = np.maximum(np.hypot(t[:, 0], t[:, 1]), 1e-9)
    return (t[:, 0] * p[:, 0] + t[:, 1] * p[:, 1]) / norm


def _albedo(pattern, rgb, p, n, paint_fn):
    """Per-hit albedo (M, 3) from the base colour and the procedural pattern."""
    out = rgb.astype(np.float64).copy()
    fine = value_noise(p, 0.35)
    out *= (0.92 + 0.16 * fine)[:, None]
    wall = np.abs(n[:, 2]) < 0.5
    along = _along_face(p, n)
    z = p[:, 2]

    m = pattern == PATTERNS["facade"]
    win = m & wall & (np.mod(along, 3.0) > 0.8) & (np.mod(along, 3.0) < 2.2) \
        & (np.mod(z, 3.2) > 1.1) & (np.mod(z, 3.2) < 2.5) & (z > 1.0)
    out[win] = WINDOW * (0.8 + 0.6 * value_noise(p[win], 3.0, 1))[:, None]
    out[m & ~wall] *= 0.6
    m = pattern == PATTERNS["paving"]
    checker = (np.floor(p[:, 0] / 0.8) + np.floor(p[:, 1] / 0.8)) % 2
    out[m] *= (0.88 + 0.2 * checker[m])[:, None]
    m = pattern == PATTERNS["parking"]
    line = m & (np.mod(p[:, 0] + 0.1, 2.6) < 0.15)
    out[line] = PAINT
    m = pattern == PATTERNS["leafy"]
    out[m] *= (0.55 + 0.9 * value_noise(p[m], 0.3, 2))[:, None]
    m = pattern == PATTERNS["asphalt"]
    out[m] *= (0.85 + 0.3 * value_noise(p[m], 0.15, 3))[:, None]
    if paint_fn is not None and m.any():
        painted = np.zeros(len(p), dtype=bool)
        painted[m] = paint_fn(p[m, 0], p[m, 1])
        out[painted] = PAINT
    m = pattern == PATTERNS["striped"]
    red = np.mod(along + z, 0.8) < 0.4
    out[m & ~red] = (0.92, 0.92, 0.90)
    m = pattern == PATTERNS["banded"]
    band = m & (z > 0.45) & (z < 0.7)
    out[band] = (0.95, 0.95, 0.95)
    m = pattern == PATTERNS["glass"]
    out[m] = out[m] * 0.8 + 0.1 * value_noise(p[m], 1.0, 4)[:, None]
    m = pattern == PATTERNS["bus"]
    bus_win = m & wall & (z > 1.4) & (z < 2.7) & (np.mod(along, 1.6) < 1.3)
    out[bus_win] = WINDOW
    m = pattern == PATTERNS["grass"]
    out[m] *= (0.7 + 0.6 * value_noise(p[m], 0.25, 5))[:, None]
    dirt = m & (value_noise(p, 1.7, 6) > 0.8)
    out[dirt] = out[dirt] * 0.4 + np.array([0.42, 0.36, 0.24]) * 0.6
    return np.clip(out, 0.0, 1.0)


def shade(hits: RayHits, origins: np.ndarray, dirs: np.ndarray, prims: PrimitiveSet,
          paint_fn=None) -> np.ndarray:
    """Colours (R, 3) float in [0, 1] of rays with the given hits (see the module doc)."""
    colour = np.zeros((len(dirs), 3))
    sky_w = np.clip(dirs[:, 2], 0.0, 1.0) ** 0.6
    colour[:] = SKY_HORIZON * (1 - sky_w[:, None]) + SKY_ZENITH * sky_w[:, None]
    hit = hits.hit
    if not hit.any():
        return colour
    t = hits.t[hit]
    p = origins[hit] + t[:, None] * dirs[hit]
    n = hits.normal[hit]
    n = np.where(((n * dirs[hit]).sum(1) > 0)[:, None], -n, n)     # face the camera
    prim = hits.prim[hit]
    albedo = _albedo(prims.pattern[prim], prims.rgb[prim], p, n, paint_fn)
    light = 0.32 + 0.12 * n[:, 2] + 0.62 * np.maximum(0.0, n @ SUN_DIR)
    haze = (1.0 - np.exp(-t / 300.0))[:, None]
    colour[hit] = (albedo * light[:, None]) * (1 - haze) + SKY_HORIZON * haze
    return np.clip(colour, 0.0, 1.0)


def render_camera(spec: CameraSpec, ego_to_global: np.ndarray, prims: PrimitiveSet,
                  paint_fn=None, backend: str = "auto") -> CameraRender:
    """Render one camera of the rig at the ego pose ``ego_to_global`` (4, 4)."""
    if ego_to_global.shape != (4, 4):
        raise ValueError(f"ego_to_global: expected (4, 4), got {ego_to_global.shape}")
    H, W = spec.height, spec.width
    cam_to_global = ego_to_global @ spec.cam_to_ego
    d_cam = pixel_ray_dirs(spec.K, W, H).reshape(-1, 3)
    dirs = d_cam @ cam_to_global[:3, :3].T
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origin = cam_to_global[:3, 3]
    origins = np.broadcast_to(origin, dirs.shape)
    # Only what the horizontal field of view can reach (exact: the camera is level).
    visible = prims.cull_wedge(origin[:2], cam_to_global[:2, 2], spec.half_fov_x + _CULL_MARGIN)
    hits = cast_rays(origins, dirs, visible, backend=backend)
    depth = np.where(hits.hit, hits.t * d_cam[:, 2], 0.0).astype(np.float32).reshape(H, W)
    semantics = np.where(hits.hit, hits.occ, FREE).astype(np.uint8).reshape(H, W)
    colour = shade(hits, origins, dirs, visible, paint_fn)
    image = np.round(colour * 255.0).astype(np.uint8).reshape(H, W, 3)
    return CameraRender(image, depth, semantics, hits)
