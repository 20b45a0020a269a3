"""Occupancy grid -> one face-culled triangle mesh per Occ3D class.

Geometry (DESIGN.md §4): the grid ``occ`` has shape (X, Y, Z), is indexed [x, y, z] in
the ego frame (x forward, y left, z up) and holds Occ3D class ids 0..16, 17 = free.
Voxel (i, j, k) is the box

    [m + (i, j, k) * s,  m + (i + 1, j + 1, k + 1) * s]      m = grid.range_min, s = voxel_size

so its centre is m + ((i, j, k) + 0.5) s, and every mesh vertex is a voxel corner
m + c s with c an integer corner index in [0, X] x [0, Y] x [0, Z].

Face culling. A voxel is *solid* if it is occupied (class != 17) and kept by the mask.
Voxel p emits its face towards the axis direction d (one of +-x, +-y, +-z) iff

    solid[p]  and  not solid[p + d]          (p + d outside the grid counts as not solid)

so a masked-out neighbour is treated exactly like a free one. Two touching solid voxels
never emit the face between them, *whatever their classes*: both sides are solid, so
the face is interior to the occupied volume and nobody can see it. (Emitting it would
give two coincident, opposite-facing quads, i.e. z-fighting in every viewer.) The
price is that a class's own mesh is open where it touches another class; the union of
all class meshes is the closed boundary of the solid set.

Winding. The quad of face (p, d) lies in the plane x_a = p_a + (1 if d = +e_a else 0)
with a the axis of d. With u = a + 1, v = a + 2 (mod 3) the corners are, for d = +e_a,

    c0 = p + e_a,  c1 = c0 + e_u,  c2 = c0 + e_u + e_v,  c3 = c0 + e_v

and, for d = -e_a, the same plane at p with e_u and e_v swapped. Since e_u x e_v = e_a
(a right-handed cyclic triple) the triangles (c0, c1, c2), (c0, c2, c3) are
counter-clockwise seen from outside: their normal (c1 - c0) x (c2 - c0) = d.

Vertices are *not* shared between quads: each quad has its own four vertices with the
flat normal d, because glTF (and most renderers) store normals per vertex and a
welded cube corner would have to average three face normals into a rounded look.
Reading code that needs a welded mesh can merge vertices by position (all positions
are exact voxel corners).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..data.classes import FREE, NUM_OCC3D_CLASSES, OCC3D_CLASSES, OCC3D_PALETTE

__all__ = ["DIRECTIONS", "VoxelFaces", "ClassMesh", "solid_voxels", "occupancy_faces",
           "face_quads", "class_meshes", "check_meshes"]

# The six face directions, in the order their index (0..5) is stored in VoxelFaces.
DIRECTIONS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                      dtype=np.int64)


def _corner_table() -> np.ndarray:
    """(6, 4, 3) integer offsets of the four quad corners from voxel index p (module doc)."""
    eye = np.eye(3, dtype=np.int64)
    table = np.zeros((6, 4, 3), dtype=np.int64)
    for d, n in enumerate(DIRECTIONS):
        a = int(np.flatnonzero(n)[0])
        eu, ev = eye[(a + 1) % 3], eye[(a + 2) % 3]
        if n[a] < 0:
            eu, ev = ev, eu               # reversed order: the normal flips to -e_a
        base = eye[a] if n[a] > 0 else np.zeros(3, dtype=np.int64)
        table[d] = [base, base + eu, base + eu + ev, base + ev]
    return table


CORNERS = _corner_table()
# Two counter-clockwise triangles per quad, as indices into its four corners.
QUAD_TRIANGLES = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)


class VoxelFaces(NamedTuple):
    """The visible faces, sorted by class, then direction, then voxel (C order)."""
    voxels: np.ndarray       # (N, 3) int32 voxel indices p
    directions: np.ndarray   # (N,) uint8, index into DIRECTIONS
    classes: np.ndarray      # (N,) uint8 class of voxel p


class ClassMesh(NamedTuple):
    """One class's merged mesh, positions in metres in the ego frame."""
    cls: int                 # Occ3D class id 0..16
    name: str                # OCC3D_CLASSES[cls]
    color: np.ndarray        # (3,) uint8 sRGB palette colour
    vertices: np.ndarray     # (V, 3) float32, V = 4 * faces
    triangles: np.ndarray    # (F, 3) uint32 counter-clockwise, F = 2 * faces
    normals: np.ndarray      # (V, 3) float32 unit outward normals (flat per quad)


def _check_grid(grid, shape: tuple) -> None:
    for attr in ("range_min", "voxel_size", "shape"):
        if not hasattr(grid, attr):
            raise TypeError(f"grid: expected a GridConfig (with range_min, voxel_size, shape), "
                            f"got {type(grid).__name__}")
    if tuple(grid.shape) != tuple(shape):
        raise ValueError(f"occ: shape {tuple(shape)} does not match the grid shape "
                         f"{tuple(grid.shape)}")
    if not (np.isfinite(grid.voxel_size) and grid.voxel_size > 0):
        raise ValueError(f"grid: voxel_size must be a finite number > 0, got {grid.voxel_size}")


def _check_occ(occ) -> np.ndarray:
    occ = np.asarray(occ)
    if occ.dtype.kind not in "iu":
        raise TypeError(f"occ: expected integer class ids (uint8), got dtype {occ.dtype}")
    if occ.ndim != 3:
        raise ValueError(f"occ: expected shape (X, Y, Z), got {occ.shape}")
    if occ.size and (occ.min() < 0 or occ.max() >= NUM_OCC3D_CLASSES):
        raise ValueError(f"occ: class ids must lie in [0, {NUM_OCC3D_CLASSES - 1}], "
                         f"got [{occ.min()}, {occ.max()}]")
    return occ


def _check_mask(mask, shape: tuple) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.dtype != np.bool_ and mask.dtype.kind not in "iu":
        raise TypeError(f"mask: expected a bool or 0/1 integer array, got dtype {mask.dtype}")
    if mask.shape != tuple(shape):
        raise ValueError(f"mask: shape {mask.shape} does not match occ shape {tuple(shape)}")
    if mask.dtype != np.bool_:
        if mask.size and (mask.min() < 0 or mask.max() > 1):
            raise ValueError(f"mask: values must be 0 or 1, got [{mask.min()}, {mask.max()}]")
        mask = mask.astype(bool)
    return mask


def solid_voxels(occ, mask=None) -> np.ndarray:
    """(X, Y, Z) bool: occupied (class != free) and, if ``mask`` is given, inside it."""
    occ = _check_occ(occ)
    solid = occ != FREE
    if mask is not None:
        solid &= _check_mask(mask, occ.shape)
    return solid


def occupancy_faces(occ, grid, mask=None) -> VoxelFaces:
    """All visible voxel faces: face (p, d) iff solid[p] and not solid[p + d].

    Vectorised: ``solid`` is padded with one layer of False (the outside of the grid)
    and compared with its copy shifted by d, one whole-array comparison per direction.
    """
    occ = _check_occ(occ)
    _check_grid(grid, occ.shape)
    solid = solid_voxels(occ, mask)
    padded = np.pad(solid, 1, constant_values=False)
    X, Y, Z = occ.shape
    inner = (slice(1, X + 1), slice(1, Y + 1), slice(1, Z + 1))
    voxels, dirs = [], []
    for d, n in enumerate(DIRECTIONS):
        shifted = tuple(slice(s.start + int(k), s.stop + int(k)) for s, k in zip(inner, n))
        visible = solid & ~padded[shifted]
        idx = np.argwhere(visible).astype(np.int32)
        voxels.append(idx)
        dirs.append(np.full(len(idx), d, dtype=np.uint8))
    voxels = np.concatenate(voxels)
    dirs = np.concatenate(dirs)
    classes = occ[voxels[:, 0], voxels[:, 1], voxels[:, 2]].astype(np.uint8)
    # Stable: within a class, faces keep the (direction, voxel) order built above.
    order = np.argsort(classes, kind="stable")
    return VoxelFaces(voxels[order], dirs[order], classes[order])


def face_quads(faces: VoxelFaces, grid) -> tuple:
    """(N, 4, 3) float32 quad corners in metres and (N, 3) float32 outward normals.

    corner = range_min + (p + CORNERS[d]) * voxel_size, computed in float64 and rounded
    once to float32, so equal corners of different quads are bit-identical.
    """
    corner_idx = faces.voxels[:, None, :].astype(np.int64) + CORNERS[faces.directions]
    lo = np.asarray(grid.range_min, dtype=np.float64)
    quads = (lo + corner_idx * float(grid.voxel_size)).astype(np.float32)
    normals = DIRECTIONS[faces.directions].astype(np.float32)
    return quads, normals


def class_meshes(occ, grid, mask=None) -> list:
    """One ``ClassMesh`` per class that has visible faces, in class-id order.

    Quad q of a class owns vertices 4q..4q+3 and triangles 2q, 2q+1.
    """
    faces = occupancy_faces(occ, grid, mask)
    quads, normals = face_quads(faces, grid)
    out = []
    present, starts = np.unique(faces.classes, return_index=True)
    ends = np.append(starts[1:], len(faces.classes))
    for c, s, e in zip(present.tolist(), starts.tolist(), ends.tolist()):
        n = e - s
        base = (4 * np.arange(n, dtype=np.uint32))[:, None, None]
        tris = (base + QUAD_TRIANGLES[None]).reshape(-1, 3)
        out.append(ClassMesh(
            cls=int(c), name=OCC3D_CLASSES[c], color=OCC3D_PALETTE[c].copy(),
            vertices=np.ascontiguousarray(quads[s:e].reshape(-1, 3)),
            triangles=np.ascontiguousarray(tris, dtype=np.uint32),
            normals=np.repeat(normals[s:e], 4, axis=0)))
    return out


def check_meshes(meshes) -> list:
    """Validate a list of ClassMesh-like records before writing; returns it as a list."""
    meshes = list(meshes)
    for m in meshes:
        what = f"mesh {getattr(m, 'name', '?')!r}"
        v, t, nrm = np.asarray(m.vertices), np.asarray(m.triangles), np.asarray(m.normals)
        if v.dtype != np.float32 or v.ndim != 2 or v.shape[1] != 3:
            raise TypeError(f"{what}: vertices must be (V, 3) float32, got {v.shape} {v.dtype}")
        if t.dtype != np.uint32 or t.ndim != 2 or t.shape[1] != 3:
            raise TypeError(f"{what}: triangles must be (F, 3) uint32, got {t.shape} {t.dtype}")
        if nrm.shape != v.shape or nrm.dtype != np.float32:
            raise TypeError(f"{what}: normals must be {v.shape} float32, got {nrm.shape} {nrm.dtype}")
        if t.size and int(t.max()) >= len(v):
            raise ValueError(f"{what}: triangles index vertex {int(t.max())} of {len(v)}")
        if not 0 <= int(m.cls) < FREE:
            raise ValueError(f"{what}: class id must lie in [0, {FREE - 1}], got {m.cls}")
        if not np.isfinite(v).all():
            raise ValueError(f"{what}: vertices must be finite")
    return meshes
