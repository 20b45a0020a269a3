"""Occ3D semantics: voxelise the world at a keyframe into the ego-frame grid.

Grid (DESIGN.md §4): indexed [x, y, z] in the ego frame (x forward, y left, z
up), voxel centre = range_min + (i + 0.5) * voxel_size; Occ3D's 200 x 200 x 16
at 0.4 m over [-40, -40, -1, 40, 40, 5.4] by default. Class 17 = free.

How a voxel gets its class (our reading; Occ3D builds its labels from
accumulated LiDAR points, we have the exact geometry instead):
1. Ground. The ground surface z = 0 lies inside exactly one layer, the one
   with index k_g = floor(-z_min / voxel_size) (k_g = 2, z in [-0.2, 0.2] for
   Occ3D); every voxel of that layer gets the label of the ground region at its
   column centre (driveable surface, sidewalk, terrain, other flat). Layers
   below the ground are free (and unobserved: no ray reaches them).
2. Objects (boxes, cylinders, spheres). Each voxel is probed at n^3
   sub-sample points (n = 2: the centres of its eight octants, 0.1 m from the
   voxel centre for 0.4 m voxels). A primitive that contains at least one
   sub-sample claims the voxel, so every primitive thicker than
   sqrt(2) * voxel / n (0.28 m) shows up. Solids are filled: a building's
   inside is occupied too (it is not observed, see ``visibility.py``).
3. Conflicts are settled by a class priority: agents and small objects (Occ3D
   0..10) > manmade and vegetation (15, 16) > flat ground (11..14); at equal
   priority the later primitive (order boxes, cylinders, spheres) wins. So a
   car standing on the road owns the ground-layer voxels it reaches into.

``voxelize_numba`` (parallel over x slices; each voxel is written by one
thread, in primitive order) and ``voxelize_numpy`` (one vectorised block per
primitive) have the same signature and give identical grids.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .. import pmath
from ...config import OCC3D_GRID, GridConfig
from ...core.backend import backend_name
from ..classes import DEFAULT_MERGE_LUT, FREE
from .primitives import PrimitiveSet
from .raycast import _ground_labels_numpy

__all__ = ["voxelize_world", "voxelize_numba", "voxelize_numpy", "object_voxel_ranges",
           "PRIORITY", "ground_layer_index", "SUBSAMPLES"]

SUBSAMPLES = 2
PRIORITY = np.zeros(18, dtype=np.int64)
PRIORITY[0:11] = 3
PRIORITY[15:17] = 2
PRIORITY[11:15] = 1
PRIORITY[17] = 0


def ground_layer_index(grid: GridConfig) -> int:
    """The z layer that contains the ground surface z = 0."""
    k = int(np.floor(-grid.range_min[2] / grid.voxel_size))
    if not 0 <= k < grid.shape[2]:
        raise ValueError(f"grid z range {grid.range_min[2]}..{grid.range_max[2]} does not contain z = 0")
    return k


def object_voxel_ranges(boxes, cylinders, spheres, grid_min, voxel_size, shape) -> np.ndarray:
    """Inclusive voxel index ranges (No, 6) = [i0, j0, k0, i1, j1, k1] of each object's AABB.

    An object entirely outside the grid gets an empty range (i1 < i0).
    """
    ext_b = np.stack([np.abs(boxes[:, 3] * boxes[:, 6]) + np.abs(boxes[:, 4] * boxes[:, 7]),
                      np.abs(boxes[:, 3] * boxes[:, 7]) + np.abs(boxes[:, 4] * boxes[:, 6]),
                      boxes[:, 5]], axis=1)
    lo = np.concatenate([boxes[:, :3] - ext_b,
                         np.stack([cylinders[:, 0] - cylinders[:, 4], cylinders[:, 1] - cylinders[:, 4],
                                   cylinders[:, 2]], axis=1),
                         spheres[:, :3] - spheres[:, 3:4]]).reshape(-1, 3)
    hi = np.concatenate([boxes[:, :3] + ext_b,
                         np.stack([cylinders[:, 0] + cylinders[:, 4], cylinders[:, 1] + cylinders[:, 4],
                                   cylinders[:, 3]], axis=1),
                         spheres[:, :3] + spheres[:, 3:4]]).reshape(-1, 3)
    gmin, shp = np.asarray(grid_min, dtype=np.float64), np.asarray(shape)
    i0 = np.floor((lo - gmin) / voxel_size).astype(np.int64)
    i1 = np.floor((hi - gmin) / voxel_size).astype(np.int64)
    outside = np.any((i1 < 0) | (i0 > shp - 1), axis=1)
    i0, i1 = np.clip(i0, 0, shp - 1), np.clip(i1, 0, shp - 1)
    i1[outside] = i0[outside] - 1
    return np.concatenate([i0, i1], axis=1)


@njit(cache=True)
def _inside(kind, k, px, py, pz, boxes, cylinders, spheres):
    if kind == 0:
        b = boxes[k]
        dx, dy = px - b[0], py - b[1]
        lx, ly = b[6] * dx + b[7] * dy, -b[7] * dx + b[6] * dy
        return abs(lx) <= b[3] and abs(ly) <= b[4] and abs(pz - b[2]) <= b[5]
    if kind == 1:
        c = cylinders[k]
        dx, dy = px - c[0], py - c[1]
        return dx * dx + dy * dy <= c[4] * c[4] and c[2] <= pz and pz <= c[3]
    s = spheres[k]
    dx, dy, dz = px - s[0], py - s[1], pz - s[2]
    return dx * dx + dy * dy + dz * dz <= s[3] * s[3]


@njit(parallel=True, cache=True)
def voxelize_numba(boxes, cylinders, spheres, obj_class, ranges, ground_class, ground_layer,
                   grid_min, voxel_size, shape, nsub, priority):
    """The semantics grid (X, Y, Z) uint8; see the module docstring."""
    X, Y, Z = shape[0], shape[1], shape[2]
    nb, nc = boxes.shape[0], cylinders.shape[0]
    sem = np.full((X, Y, Z), 17, dtype=np.uint8)
    for i in prange(X):
        for j in range(Y):
            sem[i, j, ground_layer] = ground_class[i, j]
        for k in range(obj_class.shape[0]):
            if i < ranges[k, 0] or i > ranges[k, 3]:
                continue
            if k < nb:
                kind, kk = 0, k
            elif k < nb + nc:
                kind, kk = 1, k - nb
            else:
                kind, kk = 2, k - nb - nc
            cls = obj_class[k]
            for j in range(ranges[k, 1], ranges[k, 4] + 1):
                for l in range(ranges[k, 2], ranges[k, 5] + 1):
                    if priority[cls] < priority[sem[i, j, l]]:
                        continue
                    found = False
                    for a in range(nsub):
                        px = grid_min[0] + (i + (a + 0.5) / nsub) * voxel_size
                        for b in range(nsub):
                            py = grid_min[1] + (j + (b + 0.5) / nsub) * voxel_size
                            for c in range(nsub):
                                pz = grid_min[2] + (l + (c + 0.5) / nsub) * voxel_size
                                if _inside(kind, kk, px, py, pz, boxes, cylinders, spheres):
                                    found = True
                                    break
                            if found:
                                break
                        if found:
                            break
                    if found:
                        sem[i, j, l] = cls
    return sem


def _inside_numpy(kind, geom, px, py, pz):
    if kind == 0:
        dx, dy = px - geom[0], py - geom[1]
        lx, ly = geom[6] * dx + geom[7] * dy, -geom[7] * dx + geom[6] * dy
        return (np.abs(lx) <= geom[3]) & (np.abs(ly) <= geom[4]) & (np.abs(pz - geom[2]) <= geom[5])
    if kind == 1:
        dx, dy = px - geom[0], py - geom[1]
        return (dx * dx + dy * dy <= geom[4] * geom[4]) & (geom[2] <= pz) & (pz <= geom[3])
    dx, dy, dz = px - geom[0], py - geom[1], pz - geom[2]
    return dx * dx + dy * dy + dz * dz <= geom[3] * geom[3]


def voxelize_numpy(boxes, cylinders, spheres, obj_class, ranges, ground_class, ground_layer,
                   grid_min, voxel_size, shape, nsub, priority):
    """NumPy twin of ``voxelize_numba``: one vectorised sub-block per primitive, in order."""
    X, Y, Z = (int(v) for v in shape)
    sem = np.full((X, Y, Z), FREE, dtype=np.uint8)
    sem[:, :, ground_layer] = ground_class
    nb, nc = len(boxes), len(cylinders)
    frac = (np.arange(nsub) + 0.5) / nsub
    for k in range(len(obj_class)):
        i0, j0, l0, i1, j1, l1 = ranges[k]
        if i1 < i0 or j1 < j0 or l1 < l0:
            continue
        kind, geom = (0, boxes[k]) if k < nb else ((1, cylinders[k - nb]) if k < nb + nc
                                                  else (2, spheres[k - nb - nc]))
        # Sub-sample coordinates of the block: axes (i, a), (j, b), (l, c).
        px = grid_min[0] + (np.arange(i0, i1 + 1)[:, None] + frac[None, :]) * voxel_size
        py = grid_min[1] + (np.arange(j0, j1 + 1)[:, None] + frac[None, :]) * voxel_size
        pz = grid_min[2] + (np.arange(l0, l1 + 1)[:, None] + frac[None, :]) * voxel_size
        inside = _inside_numpy(kind, geom, px[:, None, None, :, None, None],
                               py[None, :, None, None, :, None], pz[None, None, :, None, None, :])
        any_in = inside.any(axis=(3, 4, 5))
        block = sem[i0:i1 + 1, j0:j1 + 1, l0:l1 + 1]
        update = any_in & (priority[obj_class[k]] >= priority[block])
        block[update] = obj_class[k]
    return sem


def voxelize_world(prims: PrimitiveSet, ego_to_global: np.ndarray, grid: GridConfig = OCC3D_GRID,
                   nsub: int = SUBSAMPLES, backend: str = "auto") -> np.ndarray:
    """Occ3D semantics (X, Y, Z) uint8 of the world around the ego pose ``ego_to_global``."""
    if ego_to_global.shape != (4, 4):
        raise ValueError(f"ego_to_global: expected (4, 4), got {ego_to_global.shape}")
    use_numba = backend_name(backend) == "numba"     # a bad name is refused before any work
    shape = np.array(grid.shape, dtype=np.int64)
    gmin = np.array(grid.range_min, dtype=np.float64)
    size = float(grid.voxel_size)
    gmax = np.array(grid.range_max, dtype=np.float64)
    reach = float(pmath.hypot(*np.maximum(np.abs(gmin[:2]), np.abs(gmax[:2])))) + 1.0  # farthest corner
    local = prims.cull_disc(ego_to_global[:2, 3], reach)
    boxes, cyl, sph = local.objects_in_frame(pmath.invert_rigid(ego_to_global))
    obj_class = DEFAULT_MERGE_LUT[local.raw[:local.num_objects]].astype(np.int64)
    ranges = object_voxel_ranges(boxes, cyl, sph, gmin, size, shape)
    # Ground labels at the column centres, looked up in the global frame.
    cx = gmin[0] + (np.arange(shape[0]) + 0.5) * size
    cy = gmin[1] + (np.arange(shape[1]) + 0.5) * size
    CX, CY = np.meshgrid(cx, cy, indexing="ij")
    gxy = pmath.rotate_rows(np.stack([CX.ravel(), CY.ravel()], 1), ego_to_global[:2, :2]) + ego_to_global[:2, 3]
    labels = _ground_labels_numpy(gxy[:, 0], gxy[:, 1], local.rects, local.num_objects)
    ground_class = DEFAULT_MERGE_LUT[local.raw[labels]].reshape(shape[0], shape[1]).astype(np.uint8)
    fn = voxelize_numba if use_numba else voxelize_numpy
    return fn(boxes, cyl, sph, obj_class, ranges, ground_class, ground_layer_index(grid), gmin, size,
              shape, int(nsub), PRIORITY)
