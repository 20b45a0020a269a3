"""``rwref export mesh``: an occupancy grid as one face-culled, coloured mesh per class.

    rwref export mesh labels.npz --out occ.glb                 # glTF 2.0 binary
    rwref export mesh labels.npz --out occ.ply --mask none     # binary PLY, every voxel
    rwref export mesh DATASET --token TOKEN --out occ.glb

Only faces between a solid voxel and a free, masked-out or outside one are written
(``rwref.export.mesh``); the format follows the extension of --out (``mesh_formats``).
"""

from __future__ import annotations

import os
import sys

from ..cli_args import nonneg_int
from ..config import PRESETS

__all__ = ["register", "run_export_mesh", "FORMATS"]

FORMATS = (".ply", ".glb")
PROG = "rwref export mesh"
# Files that mark the root of a data set (rwref.data.writers.MANIFEST_NAME, and the
# Occ3D release's annotations.json); named here so this command does not import the
# data writers (and OpenCV) just to refuse a bad --out.
DATASET_MARKERS = ("rwref_manifest.json", "annotations.json")


def register(subparsers) -> None:
    q = subparsers.add_parser("mesh", help="occupancy -> one mesh per class (.ply or .glb)",
                              description=__doc__.split("\n\n")[0])
    q.add_argument("path", help="a labels.npz / .npz with 'semantics', or a dataset folder "
                                "(then --token is needed)")
    q.add_argument("--out", required=True, metavar="OUT.glb|OUT.ply",
                   help="output file; the extension picks the format")
    q.add_argument("--token", help="sample token when PATH is a dataset folder")
    q.add_argument("--mask", choices=["camera", "lidar", "none"], default=None,
                   help="drop voxels outside this Occ3D mask (default: camera if present)")
    q.add_argument("--preset", choices=sorted(PRESETS),
                   help="size preset of the grid (default: the preset whose grid shape matches)")
    q.add_argument("--frame", type=nonneg_int, default=None,
                   help="for a (T, X, Y, Z) sequence: the frame to export (required then)")
    q.set_defaults(func=run_export_mesh)


def _error(msg: str) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return 2


def dataset_root(path) -> str | None:
    """The data set folder ``path`` belongs to: the nearest folder at or above it holding a
    data set marker file, or the parent of a ``gts`` folder it lies in (Occ3D layout)."""
    here = os.path.realpath(os.fspath(path))
    if not os.path.isdir(here):
        here = os.path.dirname(here)
    while True:
        if any(os.path.isfile(os.path.join(here, m)) for m in DATASET_MARKERS):
            return here
        if os.path.basename(here) == "gts":
            return os.path.dirname(here)
        parent = os.path.dirname(here)
        if parent == here:
            return None
        here = parent


def _check_out(args) -> str:
    """--out must be a new .ply/.glb file outside the input and its data set; its format."""
    out = os.path.realpath(args.out)
    if out == os.path.realpath(args.path):
        raise ValueError(f"--out {args.out} is the input {args.path}; writing would replace it")
    ext = os.path.splitext(args.out)[1].lower()
    if ext not in FORMATS:
        raise ValueError(f"--out {args.out}: unknown extension {ext or '(none)'!r}; "
                         f"name a .glb or .ply file")
    if os.path.isdir(out):
        raise ValueError(f"--out {args.out} is a folder; name a file such as occ{ext}")
    from ..core.atomic import is_inside
    root = args.path if os.path.isdir(args.path) else dataset_root(args.path)
    if root is not None and is_inside(out, root):
        raise ValueError(f"--out {args.out} lies inside the data set {root}; write it elsewhere")
    return ext


def _load(args):
    """(path, semantics (X, Y, Z), mask or None, mask name, grid) from the command line."""
    from ..viz.occ_files import find_labels, load_occupancy_file

    path = args.path
    if os.path.isdir(path):
        if not args.token:
            raise ValueError(f"{path}: is a folder; pass --token TOKEN to pick a sample")
        path, _ = find_labels(path, args.token)
    elif args.token:
        raise ValueError(f"--token is only used with a dataset folder, but {path} is not one")
    occ = load_occupancy_file(path, args.preset)
    mask_name = args.mask or ("camera" if occ.mask_camera is not None else "none")
    mask = None
    if mask_name != "none":
        mask = occ.mask_camera if mask_name == "camera" else occ.mask_lidar
        if mask is None:
            raise ValueError(f"{occ.path}: --mask {mask_name} needs key 'mask_{mask_name}', "
                             f"which the file does not have")
    sem = occ.semantics
    if sem.ndim == 4:
        T = sem.shape[0]
        if args.frame is None or args.frame >= T:
            got = "" if args.frame is None else f" (got --frame {args.frame})"
            raise ValueError(f"{occ.path}: 'semantics' is a sequence of {T} frames; pass "
                             f"--frame I with I in 0..{T - 1}{got}")
        sem = sem[args.frame]
        if mask is not None and mask.ndim == 4:
            mask = mask[args.frame]
    elif args.frame is not None:
        raise ValueError(f"--frame is only used with a (T, X, Y, Z) sequence, but "
                         f"{occ.path} holds one grid {sem.shape}")
    return occ.path, sem, mask, mask_name, occ.grid


def _size(n: int) -> str:
    return f"{n / 1e6:.2f} MB" if n >= 1e5 else f"{n / 1e3:.1f} kB"


def run_export_mesh(args) -> int:
    from .mesh import class_meshes
    from .mesh_formats import write_glb, write_mesh_ply

    try:
        ext = _check_out(args)
        source, sem, mask, mask_name, grid = _load(args)
        meshes = class_meshes(sem, grid, mask)
    except (ValueError, TypeError) as e:
        return _error(str(e))
    try:
        size = (write_glb if ext == ".glb" else write_mesh_ply)(args.out, meshes)
    except OSError as e:                  # an unwritable place, a full disk
        return _error(f"could not write {args.out}: {e.strerror or e}")
    faces = sum(len(m.triangles) for m in meshes) // 2
    print(f"{source}: grid {tuple(grid.shape)} at {grid.voxel_size:g} m, mask {mask_name}: "
          f"{len(meshes)} classes, {faces} faces, {2 * faces} triangles, {4 * faces} vertices")
    for m in meshes:
        print(f"  {m.cls:2d} {m.name:<22s} {len(m.triangles) // 2:8d} faces")
    if not meshes:
        print("  (no occupied voxels: the file holds an empty scene)")
    print(f"wrote {args.out} ({_size(size)}, {size} bytes)")
    return 0
