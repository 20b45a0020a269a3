"""Occ3D visibility masks by 3D DDA voxel traversal (Amanatides & Woo, 1987).

A ray o + t d (unit d, ego frame) is clipped to the grid box, then walks from
voxel to voxel: with tMax_a the t of the next boundary along axis a and
tDelta_a = voxel_size / |d_a|, each step moves along the axis of the smallest
tMax (ties: x before y before z) and adds tDelta to it. Every voxel visited is
marked. The walk stops
* when the next boundary lies beyond the ray's end t_end (so the voxel that
  contains o + t_end d is the last one marked),
* when it leaves the grid, or
* (if ``stop_at_occupied``) right after marking the first occupied voxel.

The two Occ3D masks (our reading of Occ3D's ray casting):
* ``mask_lidar``: every voxel a LiDAR ray traverses on its way from the sensor
  to its return point, the return's voxel included; rays without a return
  (sky, beyond range) observe nothing.
* ``mask_camera``: every voxel a camera ray traverses up to and including the
  first occupied voxel of the semantics grid (or until it leaves the grid).
The inside of a solid, and anything hidden behind it, is never marked.

Which camera rays (``camera_mask_rays``)? Rays through the pixels would leave
holes: far voxels fall between neighbouring rays, and the ground is worse,
because at grazing angles consecutive rows of rays land far apart on it (a
0.35 degree step lands 0.5 m apart at 10 m). So each camera casts a
spherical fan instead, clipped to its image: azimuths every ``max_step_deg``
(<= 0.35 m apart at the grid's far corner), elevations every ``max_step_deg``
plus extra rows below the horizon that land every ``ground_step`` metres on
the top of the ground layer out to the grid's corner. The mask therefore does
not depend on the image resolution, only on the cameras' fields of view.

``dda_mark_numba`` (parallel over rays; concurrent writes only ever store the
value 1, so they cannot conflict) and ``dda_mark_numpy`` (all rays step
together, vectorised) have the same signature and give identical masks.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .. import pmath
from ...config import OCC3D_GRID, GridConfig
from ...core.backend import backend_name
from ..classes import FREE

__all__ = ["dda_mark_numba", "dda_mark_numpy", "mask_from_rays", "lidar_mask", "camera_mask",
           "camera_mask_rays"]

_EPS = 1e-12


@njit(cache=True)
def _axis_setup(o, d, i, lo, voxel_size):
    """(step, tMax, tDelta) of one axis for a ray in voxel i."""
    if abs(d) < _EPS:
        return 0, np.inf, np.inf
    if d > 0:
        return 1, (lo + (i + 1) * voxel_size - o) / d, voxel_size / d
    return -1, (lo + i * voxel_size - o) / d, -voxel_size / d


@njit(parallel=True, cache=True)
def dda_mark_numba(origins, dirs, t_end, stop_at_occupied, occupied, grid_min, voxel_size, shape):
    """Mark (X, Y, Z) uint8 voxels traversed by R rays; see the module docstring."""
    mask = np.zeros((shape[0], shape[1], shape[2]), dtype=np.uint8)
    for r in prange(origins.shape[0]):
        # Clip the ray to the grid box: t in [t0, t1].
        t0, t1 = 0.0, t_end[r]
        ok = True
        for a in range(3):
            o, d = origins[r, a], dirs[r, a]
            lo, hi = grid_min[a], grid_min[a] + shape[a] * voxel_size
            if abs(d) < _EPS:
                if o < lo or o >= hi:
                    ok = False
            else:
                ta, tb = (lo - o) / d, (hi - o) / d
                if ta > tb:
                    ta, tb = tb, ta
                t0 = max(t0, ta)
                t1 = min(t1, tb)
        if not ok or t0 > t1:
            continue
        ox, oy, oz = origins[r, 0], origins[r, 1], origins[r, 2]
        dx, dy, dz = dirs[r, 0], dirs[r, 1], dirs[r, 2]
        i = min(max(int(math.floor((ox + t0 * dx - grid_min[0]) / voxel_size)), 0), shape[0] - 1)
        j = min(max(int(math.floor((oy + t0 * dy - grid_min[1]) / voxel_size)), 0), shape[1] - 1)
        k = min(max(int(math.floor((oz + t0 * dz - grid_min[2]) / voxel_size)), 0), shape[2] - 1)
        si, tmi, tdi = _axis_setup(ox, dx, i, grid_min[0], voxel_size)
        sj, tmj, tdj = _axis_setup(oy, dy, j, grid_min[1], voxel_size)
        sk, tmk, tdk = _axis_setup(oz, dz, k, grid_min[2], voxel_size)
        while True:
            mask[i, j, k] = 1
            if stop_at_occupied and occupied[i, j, k]:
                break
            if tmi <= tmj and tmi <= tmk:          # step along x
                if tmi > t1:
                    break
                i += si
                if i < 0 or i >= shape[0]:
                    break
                tmi += tdi
            elif tmj <= tmk:                       # step along y
                if tmj > t1:
                    break
                j += sj
                if j < 0 or j >= shape[1]:
                    break
                tmj += tdj
            else:                                  # step along z
                if tmk > t1:
                    break
                k += sk
                if k < 0 or k >= shape[2]:
                    break
                tmk += tdk
    return mask


def dda_mark_numpy(origins, dirs, t_end, stop_at_occupied, occupied, grid_min, voxel_size, shape):
    """NumPy twin of ``dda_mark_numba``: all rays take their steps together.

    The per-ray state (voxel, tMax, tDelta, ...) is kept only for the rays still
    walking, so each round costs in proportion to the rays left.
    """
    shape = np.asarray(shape, dtype=np.int64)
    mask = np.zeros(tuple(shape), dtype=np.uint8)
    lo = np.asarray(grid_min, dtype=np.float64)
    hi = lo + shape * voxel_size
    parallel = np.abs(dirs) < _EPS
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (lo - origins) / dirs, (hi - origins) / dirs
    t_in = np.where(parallel, -np.inf, np.minimum(ta, tb))
    t_out = np.where(parallel, np.inf, np.maximum(ta, tb))
    ok = ~(parallel & ((origins < lo) | (origins >= hi))).any(axis=1)
    t0 = np.maximum(0.0, t_in.max(axis=1))
    t1 = np.minimum(t_end, t_out.min(axis=1))
    live = ok & (t0 <= t1)
    o, d, t0, t1, par = origins[live], dirs[live], t0[live], t1[live], parallel[live]
    idx = np.clip(np.floor((o + t0[:, None] * d - lo) / voxel_size).astype(np.int64), 0, shape - 1)
    step = np.where(par, 0, np.where(d > 0, 1, -1))
    with np.errstate(divide="ignore", invalid="ignore"):
        boundary = lo + (idx + (step > 0)) * voxel_size
        tmax = np.where(par, np.inf, (boundary - o) / d)
        tdelta = np.where(par, np.inf, np.where(d > 0, voxel_size / d, -voxel_size / d))
    while len(idx):
        mask[idx[:, 0], idx[:, 1], idx[:, 2]] = 1
        alive = np.ones(len(idx), dtype=bool)
        if stop_at_occupied:
            alive &= ~occupied[idx[:, 0], idx[:, 1], idx[:, 2]].astype(bool)
        rows = np.arange(len(idx))
        m = np.argmin(tmax, axis=1)                     # first minimum: x, then y, then z
        alive &= tmax[rows, m] <= t1
        idx[rows, m] += step[rows, m]
        tmax[rows, m] += tdelta[rows, m]
        alive &= (idx[rows, m] >= 0) & (idx[rows, m] < shape[m])
        idx, tmax, tdelta, step, t1 = idx[alive], tmax[alive], tdelta[alive], step[alive], t1[alive]
    return mask


def mask_from_rays(origins, dirs, t_end, occupied, stop_at_occupied: bool,
                   grid: GridConfig = OCC3D_GRID, backend: str = "auto") -> np.ndarray:
    """Checked entry to the DDA kernels: origins/dirs (R, 3) ego frame, t_end (R,) or scalar."""
    origins = np.ascontiguousarray(np.broadcast_to(origins, np.shape(dirs)), dtype=np.float64)
    dirs = np.ascontiguousarray(dirs, dtype=np.float64)
    if dirs.ndim != 2 or dirs.shape[1] != 3:
        raise ValueError(f"dirs: expected (R, 3), got {dirs.shape}")
    shape = np.array(grid.shape, dtype=np.int64)
    if occupied.shape != tuple(shape):
        raise ValueError(f"occupied: expected {tuple(shape)}, got {occupied.shape}")
    t_end = np.broadcast_to(np.asarray(t_end, dtype=np.float64), (len(dirs),)).copy()
    fn = dda_mark_numba if backend_name(backend) == "numba" else dda_mark_numpy
    return fn(origins, dirs, t_end, bool(stop_at_occupied), np.ascontiguousarray(occupied, bool),
              np.array(grid.range_min, dtype=np.float64), float(grid.voxel_size), shape)


def lidar_mask(origin_ego, dirs_ego, t_hit, semantics, grid: GridConfig = OCC3D_GRID,
               backend: str = "auto") -> np.ndarray:
    """mask_lidar from the rays that returned a point (t_hit finite)."""
    ret = np.isfinite(t_hit)
    return mask_from_rays(origin_ego, dirs_ego[ret], t_hit[ret], semantics != FREE, False, grid,
                          backend)


def camera_mask_rays(cameras, max_step_deg: float = 0.35, ground_step: float = 0.25,
                     grid: GridConfig = OCC3D_GRID):
    """Ego-frame (origins, dirs) of the camera-visibility rays of all ``rig.CameraSpec`` s.

    Level cameras (no pitch, no roll) are assumed, as in ``rig``.
    """
    step = np.deg2rad(max_step_deg)
    ground_top = grid.range_min[2] + (np.floor(-grid.range_min[2] / grid.voxel_size) + 1) * grid.voxel_size
    reach = float(pmath.hypot(max(abs(grid.range_min[0]), grid.range_max[0]),
                           max(abs(grid.range_min[1]), grid.range_max[1]))) + 2.0
    origins, dirs = [], []
    for cam in cameras:
        fx, fy, cx, cy = cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]
        az = np.arange(-pmath.arctan(cx / fx), pmath.arctan((cam.width - cx) / fx) + step, step)
        el_lo, el_hi = -pmath.arctan((cam.height - cy) / fy), pmath.arctan(cy / fy)
        height = cam.cam_to_ego[2, 3] - ground_top
        d = np.arange(ground_step, reach + ground_step, ground_step)
        el = np.concatenate([np.arange(el_lo, el_hi + step, step), -pmath.arctan(height / d)])
        A, E = np.meshgrid(az, el)
        # In the camera frame (x right, y down, z forward): azimuth about y, elevation up.
        d_cam = np.stack([pmath.cos(E) * pmath.sin(A), -pmath.sin(E), pmath.cos(E) * pmath.cos(A)], -1).reshape(-1, 3)
        u = fx * d_cam[:, 0] / d_cam[:, 2] + cx
        v = fy * d_cam[:, 1] / d_cam[:, 2] + cy
        # The first and last azimuth and elevation rays land on the image border in exact
        # arithmetic; a margin keeps them whatever the last bit of arctan (a last-bit flip
        # would drop or keep a whole fan of rays, hundreds of mask voxels).
        eps = 1e-6
        keep = (u >= -eps) & (u <= cam.width + eps) & (v >= -eps) & (v <= cam.height + eps)
        d_ego = pmath.rotate_rows(d_cam[keep], cam.cam_to_ego[:3, :3])
        dirs.append(d_ego)
        origins.append(np.broadcast_to(cam.cam_to_ego[:3, 3], d_ego.shape))
    return np.concatenate(origins), np.concatenate(dirs)


def camera_mask(cameras, semantics, grid: GridConfig = OCC3D_GRID, max_step_deg: float = 0.35,
                backend: str = "auto", rays=None) -> np.ndarray:
    """mask_camera: voxels seen by at least one camera, up to the first occupied one.

    ``rays`` (origins, dirs) from ``camera_mask_rays`` may be passed to reuse them.
    """
    origins, dirs = rays if rays is not None else camera_mask_rays(cameras, max_step_deg, grid=grid)
    return mask_from_rays(origins, dirs, np.inf, semantics != FREE, True, grid, backend)
