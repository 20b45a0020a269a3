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

from .. import pmath
from ..classes import FREE
from .primitives import PATTERNS, PrimitiveSet
from .raycast import RayHits, cast_rays
from .rig import CameraSpec, pixel_ray_dirs

__all__ = ["CameraRender", "render_camera", "render_cameras", "shade", "value_noise", "SUN_DIR"]

SUN_DIR = np.array([-0.35, 0.45, 0.82]) / np.sqrt(0.35 ** 2 + 0.45 ** 2 + 0.82 ** 2)
SKY_HORIZON = np.array([0.80, 0.86, 0.92])
SKY_ZENITH = np.array([0.38, 0.58, 0.86])
PAINT = np.array([0.88, 0.88, 0.84])
WINDOW = np.array([0.14, 0.19, 0.28])


class CameraRender(NamedTuple):
    image: np.ndarray       # (H, W, 3) uint8 RGB
    depth: np.ndarray       # (H, W) float32 camera z, 0 where sky
    semantics: np.ndarray   # (H, W) uint8 Occ3D class, 17 where sky
    hits: RayHits           # per pixel (row-major), prim indexing the PrimitiveSet rendered


def value_noise(p: np.ndarray, scale: float, salt: int = 0) -> np.ndarray:
    """A hash of the integer cell floor(p / scale) of points p (M, 3), in [0, 1]."""
    cell = np.floor(p / scale).astype(np.int64)
    h = (cell[:, 0] * 73856093) ^ (cell[:, 1] * 19349663) ^ (cell[:, 2] * 83492791) ^ (salt * 2654435761)
    h = (h ^ (h >> 13)) * 1274126177
    h = h ^ (h >> 16)
    return (h & 0xFFFF).astype(np.float64) / 65535.0


def _along_face(p, n):
    """Horizontal coordinate along a vertical face (the tangent (-n_y, n_x) dotted with p)."""
    norm = np.maximum(pmath.hypot(n[:, 0], n[:, 1]), 1e-9)
    return (-n[:, 1] * p[:, 0] + n[:, 0] * p[:, 1]) / norm


# One function per pattern: (albedo (m, 3), hit points (m, 3), normals (m, 3), paint_fn) -> albedo.
def _facade(a, p, n, paint_fn):
    wall, along, z = np.abs(n[:, 2]) < 0.5, np.mod(_along_face(p, n), 3.0), p[:, 2]
    win = wall & (along > 0.8) & (along < 2.2) & (np.mod(z, 3.2) > 1.1) & (np.mod(z, 3.2) < 2.5) \
        & (z > 1.0)
    a[win] = WINDOW * (0.8 + 0.6 * value_noise(p[win], 3.0, 1))[:, None]   # some windows lit
    a[~wall] *= 0.6                                                          # roofs
    return a


def _paving(a, p, n, paint_fn):
    checker = (np.floor(p[:, 0] / 0.8) + np.floor(p[:, 1] / 0.8)) % 2
    return a * (0.88 + 0.2 * checker)[:, None]


def _parking(a, p, n, paint_fn):
    a[np.mod(p[:, 0] + 0.1, 2.6) < 0.15] = PAINT
    return a


def _leafy(a, p, n, paint_fn):
    return a * (0.55 + 0.9 * value_noise(p, 0.3, 2))[:, None]


def _asphalt(a, p, n, paint_fn):
    a = a * (0.85 + 0.3 * value_noise(p, 0.15, 3))[:, None]
    if paint_fn is not None:
        a[paint_fn(p[:, 0], p[:, 1])] = PAINT
    return a


def _striped(a, p, n, paint_fn):
    a[np.mod(_along_face(p, n) + p[:, 2], 0.8) >= 0.4] = (0.92, 0.92, 0.90)
    return a


def _banded(a, p, n, paint_fn):
    a[(p[:, 2] > 0.45) & (p[:, 2] < 0.7)] = (0.95, 0.95, 0.95)
    return a


def _glass(a, p, n, paint_fn):
    return a * 0.8 + 0.1 * value_noise(p, 1.0, 4)[:, None]


def _bus(a, p, n, paint_fn):
    z = p[:, 2]
    a[(np.abs(n[:, 2]) < 0.5) & (z > 1.4) & (z < 2.7) & (np.mod(_along_face(p, n), 1.6) < 1.3)] = WINDOW
    return a


def _grass(a, p, n, paint_fn):
    a = a * (0.7 + 0.6 * value_noise(p, 0.25, 5))[:, None]
    dirt = value_noise(p, 1.7, 6) > 0.8
    a[dirt] = a[dirt] * 0.4 + np.array([0.42, 0.36, 0.24]) * 0.6
    return a


_PATTERN_FNS = {PATTERNS["facade"]: _facade, PATTERNS["paving"]: _paving,
                PATTERNS["parking"]: _parking, PATTERNS["leafy"]: _leafy,
                PATTERNS["asphalt"]: _asphalt, PATTERNS["striped"]: _striped,
                PATTERNS["banded"]: _banded, PATTERNS["glass"]: _glass, PATTERNS["bus"]: _bus,
                PATTERNS["grass"]: _grass}


def _albedo(pattern, rgb, p, n, paint_fn):
    """Per-hit albedo (M, 3): the base colour with a little noise, then its pattern."""
    out = rgb.astype(np.float64) * (0.92 + 0.16 * value_noise(p, 0.35))[:, None]
    order = np.argsort(pattern, kind="stable")
    ids, starts = np.unique(pattern[order], return_index=True)
    for pid, sl in zip(ids, np.split(order, starts[1:])):
        fn = _PATTERN_FNS.get(int(pid))
        if fn is not None:
            out[sl] = fn(out[sl], p[sl], n[sl], paint_fn)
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
    n = n * np.where(pmath.dot_rows(n, dirs[hit]) > 0, -1.0, 1.0)[:, None]  # face the camera
    prim = hits.prim[hit]
    albedo = _albedo(prims.pattern[prim], prims.rgb[prim], p, n, paint_fn)
    light = 0.32 + 0.12 * n[:, 2] + 0.62 * np.maximum(0.0, pmath.dot_rows(n, SUN_DIR))
    haze = (1.0 - pmath.exp(-t / 300.0))[:, None]
    colour[hit] = (albedo * light[:, None]) * (1 - haze) + SKY_HORIZON * haze
    return np.clip(colour, 0.0, 1.0)


def render_cameras(specs, ego_to_global: np.ndarray, prims: PrimitiveSet, paint_fn=None,
                   backend: str = "auto") -> list:
    """Render the cameras ``specs`` (``rig.CameraSpec``) at the ego pose (4, 4).

    All pixels of all cameras are cast in one call (one parallel launch); the
    ray caster sorts the primitives into azimuth sectors around each camera.
    Returns one CameraRender per camera.
    """
    ego_to_global = np.asarray(ego_to_global, dtype=np.float64)
    if ego_to_global.shape != (4, 4):
        raise ValueError(f"ego_to_global: expected (4, 4), got {ego_to_global.shape}")
    d_cams, origins, dirs = [], [], []
    for spec in specs:
        cam_to_global = pmath.compose(ego_to_global, spec.cam_to_ego)
        d_cam = pixel_ray_dirs(spec.K, spec.width, spec.height).reshape(-1, 3)
        d = pmath.rotate_rows(d_cam, cam_to_global[:3, :3])
        d_cams.append(d_cam)
        dirs.append(d / np.linalg.norm(d, axis=1, keepdims=True))
        origins.append(np.broadcast_to(cam_to_global[:3, 3], d.shape))
    origins, dirs = np.concatenate(origins), np.concatenate(dirs)
    hits = cast_rays(origins, dirs, prims, backend=backend)
    colour = shade(hits, origins, dirs, prims, paint_fn)
    out, start = [], 0
    for spec, d_cam in zip(specs, d_cams):
        H, W = spec.height, spec.width
        sl = slice(start, start + H * W)
        start += H * W
        h = RayHits(*(field[sl] for field in hits))
        depth = np.where(h.hit, h.t * d_cam[:, 2], 0.0).astype(np.float32).reshape(H, W)
        semantics = np.where(h.hit, h.occ, FREE).astype(np.uint8).reshape(H, W)
        image = np.round(colour[sl] * 255.0).astype(np.uint8).reshape(H, W, 3)
        out.append(CameraRender(image, depth, semantics, h))
    return out


def render_camera(spec: CameraSpec, ego_to_global: np.ndarray, prims: PrimitiveSet,
                  paint_fn=None, backend: str = "auto") -> CameraRender:
    """Render one camera of the rig at the ego pose ``ego_to_global`` (4, 4)."""
    return render_cameras([spec], ego_to_global, prims, paint_fn, backend)[0]
