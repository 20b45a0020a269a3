"""Occupancy grid -> one three.js ``InstancedMesh`` of shaded cubes (DESIGN.md §9).

An occupancy grid O (X, Y, Z) holds Occ3D class ids (0..16 objects and stuff, 17 free),
indexed [x, y, z] in the ego frame (x forward, y left, z up). Voxel (i, j, k) has its
centre at ``range_min + ((i, j, k) + 0.5) * voxel_size`` (DESIGN.md §4 "Geometry").

Drawing 40k voxels as 40k meshcat ``Box`` objects is slow (one scene node each). One
``InstancedMesh`` draws the same cube M times in a single draw call: it carries one
4x4 matrix per instance (``instanceMatrix``, here a pure translation to the voxel
centre) and one RGB colour per instance (``instanceColor``).

How meshcat reads it (checked in meshcat 0.3.2's bundled ``viewer/dist/main.min.js``,
three.js r132): ``ObjectLoader.parseObject`` has a ``case "InstancedMesh"`` that does

    mesh = new InstancedMesh(geometry, material, data.count)
    mesh.instanceMatrix = new InstancedBufferAttribute(new Float32Array(data.instanceMatrix.array), 16)
    if (data.instanceColor !== undefined)
        mesh.instanceColor = new InstancedBufferAttribute(new Float32Array(data.instanceColor.array),
                                                          data.instanceColor.itemSize)

so ``instanceMatrix.array`` must hold ``16 * count`` numbers (column-major matrices,
the translation in entries 12..14) and ``instanceColor.array`` ``3 * count`` numbers in
[0, 1]. The shader multiplies the material colour (white here) by the instance colour
and by the Lambert lighting, which gives the cubes their shaded faces.

A panel is drawn as one InstancedMesh per class (``class_layers``), not one for the whole
grid: meshcat lists every scene node in its control panel with a visibility checkbox,
so a node per class is what lets a viewer hide "car" with one click, while the cost stays
one draw call per class (at most 17) instead of one per voxel.
"""

from __future__ import annotations

import numpy as np

from ..config import GridConfig
from ..data.classes import FREE, OCC3D_PALETTE
from ..eval.occupancy_metrics import check_occupancy

from .commands import stable_uuid

__all__ = ["voxel_centers", "occupied_voxels", "voxel_colors", "instanced_cubes_object",
           "occupancy_object", "class_layers", "check_mask"]


def voxel_centers(grid: GridConfig) -> np.ndarray:
    """Centres of every voxel of ``grid`` in the ego frame: (X, Y, Z, 3) float64 metres."""
    axes = [lo + (np.arange(n) + 0.5) * grid.voxel_size
            for lo, n in zip(grid.range_min, grid.shape)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)


def check_mask(name: str, mask, shape: tuple) -> np.ndarray:
    """Validate a visibility mask (X, Y, Z) (bool, or integers 0/1); returns it as bool."""
    if not isinstance(mask, np.ndarray):
        raise TypeError(f"{name}: expected a numpy array, got {type(mask).__name__}")
    if mask.shape != tuple(shape):
        raise ValueError(f"{name}: expected shape {tuple(shape)}, got {mask.shape}")
    if mask.dtype != np.bool_:
        if mask.dtype.kind not in "iu" or (mask.size and (mask.min() < 0 or mask.max() > 1)):
            raise ValueError(f"{name}: expected a bool or 0/1 integer mask, got dtype {mask.dtype}"
                             + (f" with range [{mask.min()}, {mask.max()}]"
                                if mask.dtype.kind in "iuf" and mask.size else ""))
        mask = mask.astype(bool)
    return mask


def occupied_voxels(occ: np.ndarray, grid: GridConfig, mask: np.ndarray | None = None):
    """The voxels to draw: not free and (if a mask is given) observed.

    occ  (X, Y, Z) uint8 class ids (17 = free)
    mask (X, Y, Z) bool/0-1, e.g. Occ3D ``mask_camera``; False hides the voxel
    Returns ``(centres (M, 3) float64, classes (M,) uint8)`` in C order of [x, y, z].
    """
    check_occupancy("occ", occ, grid)
    keep = occ != FREE
    if mask is not None:
        keep &= check_mask("mask", mask, occ.shape)
    idx = np.nonzero(keep)                      # three (M,) index arrays
    ijk = np.stack(idx, axis=-1).astype(np.float64)
    centres = np.asarray(grid.range_min, dtype=np.float64) + (ijk + 0.5) * grid.voxel_size
    return centres, occ[idx].astype(np.uint8)


def voxel_colors(classes: np.ndarray, palette: np.ndarray = OCC3D_PALETTE) -> np.ndarray:
    """Per-voxel RGB in [0, 1]: (M,) class ids -> (M, 3) float32 (palette / 255)."""
    classes = np.asarray(classes)
    if classes.dtype.kind not in "iu" or (classes.size and classes.max() >= len(palette)):
        raise ValueError(f"classes: expected integer ids below {len(palette)}, got {classes.dtype}")
    return (palette[classes.astype(np.intp)].astype(np.float32) / np.float32(255.0))


def instanced_cubes_object(centres: np.ndarray, colours: np.ndarray, size: float,
                           name: str = "voxels", scales: np.ndarray | None = None) -> dict:
    """The three.js JSON of ONE InstancedMesh: M cubes of edge ``size`` at ``centres``.

    centres (M, 3) ego-frame metres; colours (M, 3) RGB in [0, 1]; scales (M, 3) optional
    per-instance factors on the edge along x, y, z (the difference view draws half-height
    boxes). The arrays are left as float32 numpy arrays; ``commands.pack_command`` sends
    them as Float32Array.
    ``frustumCulled`` is off because three.js r132 culls an InstancedMesh with the bounds
    of its single cube at the origin, which would hide every voxel once the origin
    leaves the view.
    """
    centres = np.asarray(centres, dtype=np.float64)
    colours = np.asarray(colours, dtype=np.float64)
    if centres.ndim != 2 or centres.shape[1] != 3:
        raise ValueError(f"centres: expected shape (M, 3), got {centres.shape}")
    if colours.shape != centres.shape:
        raise ValueError(f"colours: expected shape {centres.shape} like centres, got {colours.shape}")
    if not np.all(np.isfinite(centres)):
        raise ValueError("centres: contains non-finite values")
    if colours.size and (colours.min() < 0 or colours.max() > 1):
        raise ValueError("colours: expected RGB values in [0, 1]")
    if not (np.isfinite(size) and size > 0):
        raise ValueError(f"size: expected a positive cube edge, got {size}")
    m = centres.shape[0]
    if scales is not None:
        scales = np.asarray(scales, dtype=np.float64)
        if scales.shape != centres.shape or not np.all(np.isfinite(scales) & (scales > 0)):
            raise ValueError(f"scales: expected positive finite factors of shape {centres.shape}")
    # One column-major 4x4 per instance: a diagonal scale (identity by default) and the
    # translation in entries 12..14.
    matrices = np.zeros((m, 16), dtype=np.float32)
    matrices[:, [0, 5, 10, 15]] = 1.0
    if scales is not None:
        matrices[:, [0, 5, 10]] = scales
    matrices[:, 12:15] = centres
    geometry_id, material_id = stable_uuid(name, "geometry"), stable_uuid(name, "material")
    return {
        "metadata": {"version": 4.5, "type": "Object"},
        "geometries": [{"uuid": geometry_id, "type": "BoxGeometry",
                        "width": float(size), "height": float(size), "depth": float(size)}],
        "materials": [{"uuid": material_id, "type": "MeshLambertMaterial",
                       "color": 0xFFFFFF, "vertexColors": False}],
        "object": {
            "uuid": stable_uuid(name, "object"),
            "type": "InstancedMesh",
            "name": name,
            "geometry": geometry_id,
            "material": material_id,
            "count": m,
            "frustumCulled": False,
            "instanceMatrix": {"itemSize": 16, "type": "Float32Array",
                               "array": matrices.reshape(-1), "normalized": False},
            "instanceColor": {"itemSize": 3, "type": "Float32Array",
                              "array": colours.astype(np.float32).reshape(-1),
                              "normalized": False},
        },
    }


def occupancy_object(occ: np.ndarray, grid: GridConfig, mask: np.ndarray | None = None,
                     palette: np.ndarray = OCC3D_PALETTE, name: str = "voxels",
                     fill: float = 1.0) -> dict:
    """Occupancy grid -> InstancedMesh JSON (cubes of edge ``fill * voxel_size``)."""
    if not 0 < fill <= 1:
        raise ValueError(f"fill: expected a value in (0, 1], got {fill}")
    centres, classes = occupied_voxels(occ, grid, mask)
    return instanced_cubes_object(centres, voxel_colors(classes, palette),
                                  fill * grid.voxel_size, name=name)


def class_layers(occ: np.ndarray, grid: GridConfig, mask: np.ndarray | None = None,
                 palette: np.ndarray = OCC3D_PALETTE, name: str = "voxels",
                 fill: float = 1.0) -> dict:
    """Occupancy grid -> ``{class id: InstancedMesh JSON}``, one mesh per class drawn.

    Only classes with at least one drawn voxel (not free, inside ``mask``) get a mesh; the
    dict is ordered by class id. Mesh names are ``f"{name}/{class id}"``.
    """
    if not 0 < fill <= 1:
        raise ValueError(f"fill: expected a value in (0, 1], got {fill}")
    centres, classes = occupied_voxels(occ, grid, mask)
    layers = {}
    for c in np.unique(classes):
        sel = classes == c
        layers[int(c)] = instanced_cubes_object(centres[sel], voxel_colors(classes[sel], palette),
                                                fill * grid.voxel_size, name=f"{name}/{int(c)}")
    return layers
