"""Occ3D-nuScenes ground truth: ``labels.npz`` files, ``annotations.json``, down-sampling.

Layout of the Occ3D-nuScenes release (its README; we write and read exactly this):

    <occ3d root>/
      gts/<scene_name>/<sample_token>/labels.npz   semantics, mask_lidar, mask_camera
      annotations.json
      imgs/CAM_*/<file>.jpg                        (the camera images; optional for us)

``labels.npz`` holds three uint8 arrays of shape (200, 200, 16), indexed [x, y, z] in
the ego frame of the LIDAR_TOP keyframe (x forward, y left, z up; range
[-40, -40, -1, 40, 40, 5.4] m, 0.4 m voxels): ``semantics`` in 0..17 (17 = free) and
the 0/1 visibility masks ``mask_lidar`` and ``mask_camera``.

``annotations.json`` (keys as used by loaders of the real file)::

    {"train_split": [scene_name, ...], "val_split": [scene_name, ...],
     "test_split": [scene_name, ...],        # only in our synthetic sets (rwref/data/splits.py)
     "scene_infos": {scene_name: {sample_token: {             # samples in time order
         "timestamp": str,                                    # the sample's microseconds
         "camera_sensor": {channel: {                         # "CAM_FRONT", ...
             "img_path": "CAM_FRONT/<file>.jpg",              # relative to imgs/
             "intrinsics": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
             "extrinsic": {"translation": [3], "rotation": [w, x, y, z]},   # cam -> ego
             "ego_pose": {"translation": [3], "rotation": [4]}},            # ego -> global
             ...},
         "ego_pose": {"translation": [3], "rotation": [4]},  # at the LIDAR_TOP keyframe
         "gt_path": "gts/<scene>/<token>/labels.npz",
         "prev": sample_token or "", "next": sample_token or ""}}}}

The Occ3D README spells the intrinsics key ``"intrinsic"``; loaders of the released
file read ``"intrinsics"``. We write ``"intrinsics"`` and accept both.
"""

from __future__ import annotations

import json
import os
from typing import NamedTuple

import numpy as np

from ..config import OCC3D_GRID, Preset
from ..core.checks import check_shape
from .classes import FREE, NUM_OCC3D_CLASSES
from .npzio import savez_deterministic

__all__ = ["OCC3D_SHAPE", "Occ3DLabels", "read_labels_npz", "write_labels_npz",
           "validate_labels", "gt_relpath", "read_annotations", "validate_annotations",
           "downsample_majority", "downsample_mask", "default_min_occupied",
           "labels_at_preset"]

OCC3D_SHAPE = OCC3D_GRID.shape  # (200, 200, 16)
_KEYS = ("semantics", "mask_lidar", "mask_camera")


class Occ3DLabels(NamedTuple):
    semantics: np.ndarray    # (X, Y, Z) uint8 in 0..17
    mask_lidar: np.ndarray   # (X, Y, Z) uint8 0/1
    mask_camera: np.ndarray  # (X, Y, Z) uint8 0/1


def gt_relpath(scene_name: str, sample_token: str) -> str:
    """``gts/<scene_name>/<sample_token>/labels.npz`` (forward slashes, as in the json)."""
    return f"gts/{scene_name}/{sample_token}/labels.npz"


def validate_labels(where: str, semantics, mask_lidar, mask_camera,
                    shape: tuple = OCC3D_SHAPE) -> Occ3DLabels:
    """Check the three arrays (shape, uint8, value ranges); ``where`` names the file.

    Masks may also be bool (converted to uint8 0/1 losslessly); anything else that is
    not uint8 is an error rather than a silent cast.
    """
    out = []
    for name, arr in zip(_KEYS, (semantics, mask_lidar, mask_camera)):
        if not isinstance(arr, np.ndarray):
            raise TypeError(f"{where}: array '{name}' is not a numpy array")
        if arr.shape != tuple(shape):
            raise ValueError(f"{where}: array '{name}' has shape {arr.shape}, expected {tuple(shape)}")
        if name != "semantics" and arr.dtype == np.bool_:
            arr = arr.astype(np.uint8)
        if arr.dtype != np.uint8:
            raise ValueError(f"{where}: array '{name}' has dtype {arr.dtype}, expected uint8")
        hi = FREE if name == "semantics" else 1
        if arr.size and int(arr.max()) > hi:
            idx = tuple(int(i) for i in np.argwhere(arr > hi)[0])
            raise ValueError(f"{where}: array '{name}' has value {int(arr[idx])} at {idx}; "
                             f"allowed values are 0..{hi}")
        out.append(arr)
    return Occ3DLabels(*out)


def read_labels_npz(path, shape: tuple = OCC3D_SHAPE) -> Occ3DLabels:
    """Load and validate one Occ3D ``labels.npz``."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"Occ3D labels file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            found = list(z.files)
            arrays = {k: z[k] for k in _KEYS if k in found}
    except Exception as e:  # a broken zip, a pickled member, ...
        raise ValueError(f"{path}: not a readable npz file ({type(e).__name__}: {e})") from e
    missing = [k for k in _KEYS if k not in arrays]
    if missing:
        raise ValueError(f"{path}: missing array(s) {missing}; found {sorted(found)}")
    arrays = [arrays[k] for k in _KEYS]
    return validate_labels(path, *arrays, shape=shape)


def write_labels_npz(path, semantics, mask_lidar, mask_camera, atomic: bool = True) -> None:
    """Validate and write one ``labels.npz`` (deterministic bytes)."""
    lab = validate_labels(os.fspath(path), semantics, mask_lidar, mask_camera)
    savez_deterministic(path, atomic=atomic, semantics=lab.semantics,
                        mask_lidar=lab.mask_lidar, mask_camera=lab.mask_camera)


# --------------------------------------------------------------------------- annotations.json

def read_annotations(path) -> dict:
    """Load and validate ``annotations.json``; returns the parsed dict."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"Occ3D annotations file not found: {path}")
    try:
        with open(path) as f:
            ann = json.load(f)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: broken JSON ({e})") from e
    validate_annotations(ann, path)
    return ann


def validate_annotations(ann, where: str = "annotations.json") -> None:
    """Raise ValueError naming the scene/sample/field that breaks the layout above."""
    if not isinstance(ann, dict):
        raise ValueError(f"{where}: top level must be an object")
    for key in ("train_split", "val_split", "scene_infos"):
        if key not in ann:
            raise ValueError(f"{where}: missing top-level key '{key}'")
    infos = ann["scene_infos"]
    if not isinstance(ann.get("test_split", []), list):
        raise ValueError(f"{where}: test_split must be a list of scene names")
    for split in ("train_split", "val_split", "test_split"):
        for name in ann.get(split, []):
            if name not in infos:
                raise ValueError(f"{where}: {split} lists scene '{name}' that has no scene_infos entry")
    for scene, samples in infos.items():
        if not isinstance(samples, dict):
            raise ValueError(f"{where}: scene_infos['{scene}'] must map sample tokens to infos")
        for token, info in samples.items():
            at = f"{where}: scene_infos['{scene}']['{token}']"
            for key in ("timestamp", "camera_sensor", "ego_pose", "gt_path", "prev", "next"):
                if key not in info:
                    raise ValueError(f"{at}: missing field '{key}'")
            _check_pose(at + "['ego_pose']", info["ego_pose"])
            check_relative_path(at + "['gt_path']", info["gt_path"])
            for cam, ci in info["camera_sensor"].items():
                cat = f"{at}['camera_sensor']['{cam}']"
                for key in ("img_path", "extrinsic", "ego_pose"):
                    if key not in ci:
                        raise ValueError(f"{cat}: missing field '{key}'")
                if "intrinsics" not in ci and "intrinsic" not in ci:
                    raise ValueError(f"{cat}: missing field 'intrinsics'")
                K = np.asarray(ci.get("intrinsics", ci.get("intrinsic")), dtype=np.float64)
                if K.shape != (3, 3):
                    raise ValueError(f"{cat}: intrinsics must be 3x3, got shape {K.shape}")
                _check_pose(cat + "['extrinsic']", ci["extrinsic"])
                _check_pose(cat + "['ego_pose']", ci["ego_pose"])


def check_relative_path(at: str, path) -> None:
    """A path from a table must stay inside the data set: relative, no '..' part."""
    if not isinstance(path, str) or not path:
        raise ValueError(f"{at}: must be a non-empty path, got {path!r}")
    parts = path.replace("\\", "/").split("/")
    if path.startswith(("/", "\\")) or os.path.isabs(path) or ".." in parts or ":" in parts[0]:
        raise ValueError(f"{at}: {path!r} leaves the data set (absolute or with '..'); "
                         f"paths in the tables are relative to the data set's root")


def _check_pose(at: str, pose) -> None:
    if not isinstance(pose, dict) or "translation" not in pose or "rotation" not in pose:
        raise ValueError(f"{at}: must have 'translation' and 'rotation'")
    if len(pose["translation"]) != 3 or len(pose["rotation"]) != 4:
        raise ValueError(f"{at}: translation must have 3 numbers and rotation 4 (w, x, y, z)")
    values = np.asarray(list(pose["translation"]) + list(pose["rotation"]), dtype=np.float64)
    if not np.isfinite(values).all():
        raise ValueError(f"{at}: translation and rotation must be finite, got {pose}")


# --------------------------------------------------------------------------- down-sampling

def default_min_occupied(factor: int) -> int:
    """Default occupancy threshold of a factor^3 block: max(1, factor^2 // 4).

    factor 1 -> 1 (identity), 2 -> 1, 4 -> 4. See ``downsample_majority``.
    """
    return max(1, (factor * factor) // 4)


def _blocks(arr: np.ndarray, factor: int, name: str) -> np.ndarray:
    """(X, Y, Z) -> (X/f, Y/f, Z/f, f^3): the voxels of each coarse block on the last axis."""
    check_shape(name, arr, (None, None, None))
    if factor < 1:
        raise ValueError(f"factor must be >= 1, got {factor}")
    X, Y, Z = arr.shape
    if X % factor or Y % factor or Z % factor:
        raise ValueError(f"{name}: shape {arr.shape} is not divisible by factor {factor}")
    f = factor
    b = arr.reshape(X // f, f, Y // f, f, Z // f, f).transpose(0, 2, 4, 1, 3, 5)
    return b.reshape(X // f, Y // f, Z // f, f ** 3)


def downsample_majority(semantics: np.ndarray, factor: int,
                        min_occupied: int | None = None) -> np.ndarray:
    """Coarsen an Occ3D class grid by ``factor`` per axis. (X, Y, Z) uint8 -> (X/f, Y/f, Z/f).

    Rule, per block of f^3 fine voxels:
      * count the non-free voxels (classes 0..16). If there are at least
        ``min_occupied`` of them (default ``max(1, f^2 // 4)``), the block is occupied
        and takes the most common NON-free class; otherwise it is free (17).
      * ties between non-free classes go to the smallest class index.

    Why not a plain majority vote: surfaces are thin. The road is one 0.4 m voxel thick,
    so a 4x4x4 block holding a flat road has 16 road and 48 free voxels, and a plain
    vote would erase every road, wall and car roof at 1.6 m. Counting only non-free
    voxels keeps a surface that crosses the block; the threshold (a quarter of one
    block face, f^2/4) drops isolated single voxels at f = 4 but keeps a 0.4 m pole
    running through the block. At f = 2 a single voxel suffices, so nothing is lost.
    The tie rule prefers small indices, which puts objects (1..10) before stuff
    (11..16): a block split evenly between a car and the road is a car, which is
    the safer reading for collision checks.
    """
    check_shape("semantics", semantics, (None, None, None))
    if semantics.dtype != np.uint8:
        raise TypeError(f"semantics: expected uint8, got {semantics.dtype}")
    if semantics.size and int(semantics.max()) > FREE:
        raise ValueError(f"semantics: values must be 0..{FREE}, found {int(semantics.max())}")
    if factor == 1:
        return semantics.copy()
    thr = default_min_occupied(factor) if min_occupied is None else int(min_occupied)
    if thr < 1:
        raise ValueError(f"min_occupied must be >= 1, got {thr}")
    blocks = _blocks(semantics, factor, "semantics")
    out_shape = blocks.shape[:3]
    flat = blocks.reshape(-1, factor ** 3).astype(np.int64)
    nb = flat.shape[0]
    # counts[b, c] = number of voxels of class c in block b, via one bincount
    ids = (np.arange(nb, dtype=np.int64)[:, None] * NUM_OCC3D_CLASSES + flat).ravel()
    counts = np.bincount(ids, minlength=nb * NUM_OCC3D_CLASSES).reshape(nb, NUM_OCC3D_CLASSES)
    occ_counts = counts[:, :FREE]
    best = np.argmax(occ_counts, axis=1)          # first maximum -> smallest index on ties
    occupied = occ_counts.sum(axis=1) >= thr
    out = np.where(occupied, best, FREE).astype(np.uint8)
    return out.reshape(out_shape)


def downsample_mask(mask: np.ndarray, factor: int, mode: str = "any") -> np.ndarray:
    """Coarsen a 0/1 visibility mask: ``any`` (default) or ``all`` of the block's voxels.

    ``any`` is the default because of how Occ3D masks look: a surface voxel is observed,
    the voxels behind it are not. A coarse block that holds a visible surface is
    therefore mostly unobserved; ``all`` would drop nearly every surface from the
    evaluation. ``any`` says "the camera saw part of this block", which is what
    evaluating a coarse prediction there needs.
    """
    if mode not in ("any", "all"):
        raise ValueError(f"mode must be 'any' or 'all', got {mode!r}")
    check_shape("mask", mask, (None, None, None))
    if factor == 1:
        return (mask != 0).astype(np.uint8)
    b = _blocks(mask, factor, "mask") != 0
    return (b.any(axis=-1) if mode == "any" else b.all(axis=-1)).astype(np.uint8)


def labels_at_preset(labels: Occ3DLabels, preset: Preset) -> Occ3DLabels:
    """Down-sample 0.4 m Occ3D labels to the preset grid (majority + 'any' masks)."""
    grid = preset.grid
    if tuple(grid.range_min) != tuple(OCC3D_GRID.range_min) or \
            tuple(grid.range_max) != tuple(OCC3D_GRID.range_max):
        raise ValueError(f"preset '{preset.name}': grid range {grid.range_min}..{grid.range_max} "
                         f"differs from Occ3D's; only pure down-sampling is supported")
    f = grid.factor_from_occ3d
    if abs(f * OCC3D_GRID.voxel_size - grid.voxel_size) > 1e-9:
        raise ValueError(f"preset '{preset.name}': voxel size {grid.voxel_size} is not an integer "
                         f"multiple of 0.4 m")
    return Occ3DLabels(downsample_majority(labels.semantics, f),
                       downsample_mask(labels.mask_lidar, f),
                       downsample_mask(labels.mask_camera, f))
