"""Read occupancy files for the viewer, checking keys, shapes and dtypes.

Accepted inputs:

* an Occ3D ``labels.npz``: uint8 (200, 200, 16) arrays ``semantics``, ``mask_lidar`` and
  ``mask_camera`` (DESIGN.md §4 "Data and labels");
* any ``.npz`` with ``semantics`` of shape (X, Y, Z), or (T, X, Y, Z) for a sequence,
  whose (X, Y, Z) is the grid of a size preset (``rwref.config.PRESETS``); masks optional;
* a dataset folder plus a sample token (``find_labels``).

Files are read with ``np.load(path, allow_pickle=False)``: an object array is refused.
Every error is a ``ValueError`` that names the file (and the key).
"""

from __future__ import annotations

import glob
import importlib
import os
from typing import NamedTuple

import numpy as np

from ..config import PRESETS, GridConfig, get_preset
from ..data.classes import NUM_OCC3D_CLASSES

__all__ = ["OccupancyFile", "SampleCameras", "load_occupancy_file", "grid_for_shape",
           "find_labels"]

MASK_KEYS = ("mask_lidar", "mask_camera")


class OccupancyFile(NamedTuple):
    path: str
    semantics: np.ndarray          # (X, Y, Z) or (T, X, Y, Z) uint8 class ids
    mask_lidar: np.ndarray | None  # same shape as semantics (or (X, Y, Z)), bool
    mask_camera: np.ndarray | None
    grid: GridConfig


def grid_for_shape(shape: tuple, preset: str | None, source: str) -> GridConfig:
    """The GridConfig whose shape is ``shape``: the named preset's, or the matching one."""
    shape = tuple(int(s) for s in shape)
    if preset is not None:
        grid = get_preset(preset).grid
        if tuple(grid.shape) != shape:
            raise ValueError(f"{source}: semantics grid {shape} does not match preset "
                             f"{preset!r} grid {tuple(grid.shape)}")
        return grid
    for p in PRESETS.values():
        if tuple(p.grid.shape) == shape:
            return p.grid
    known = ", ".join(f"{n} {tuple(p.grid.shape)}" for n, p in PRESETS.items())
    raise ValueError(f"{source}: semantics grid {shape} matches no preset grid ({known}); "
                     f"pass --preset or resample the grid")


def _read_npz(path: str) -> dict:
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as z:
            if not hasattr(z, "files"):
                raise ValueError("it holds a single array, not named arrays")
            return {k: z[k] for k in z.files}
    except ValueError as e:
        raise ValueError(f"{path}: not a readable .npz of plain arrays ({e})") from None
    except Exception as e:      # zipfile.BadZipFile, EOFError, OSError, ...
        raise ValueError(f"{path}: not a readable .npz file ({type(e).__name__}: {e})") from None


def _check_classes(path: str, key: str, arr: np.ndarray) -> np.ndarray:
    if arr.dtype.kind not in "iu":
        raise ValueError(f"{path}: '{key}' must hold integer class ids (uint8), got dtype {arr.dtype}")
    if arr.size and (arr.min() < 0 or arr.max() >= NUM_OCC3D_CLASSES):
        raise ValueError(f"{path}: '{key}' values must lie in [0, {NUM_OCC3D_CLASSES - 1}], "
                         f"got [{arr.min()}, {arr.max()}]")
    return arr.astype(np.uint8, copy=False)


def _check_mask(path: str, key: str, arr: np.ndarray, sem_shape: tuple) -> np.ndarray:
    if arr.shape != sem_shape and arr.shape != sem_shape[-3:]:
        raise ValueError(f"{path}: '{key}' has shape {arr.shape}, expected {sem_shape}"
                         + (f" or {sem_shape[-3:]}" if len(sem_shape) == 4 else ""))
    if arr.dtype != np.bool_:
        if arr.dtype.kind not in "iu" or (arr.size and (arr.min() < 0 or arr.max() > 1)):
            raise ValueError(f"{path}: '{key}' must be a 0/1 mask (uint8 or bool), got dtype "
                             f"{arr.dtype}" + (f" with values in [{arr.min()}, {arr.max()}]"
                                               if arr.size and arr.dtype.kind in "iuf" else ""))
        arr = arr.astype(bool)
    return arr


def load_occupancy_file(path, preset: str | None = None) -> OccupancyFile:
    """Load and validate one occupancy ``.npz`` (see the module docstring)."""
    path = os.fspath(path)
    data = _read_npz(path)
    if "semantics" not in data:
        raise ValueError(f"{path}: missing key 'semantics' (found {sorted(data) or 'no arrays'})")
    sem = data["semantics"]
    if sem.ndim not in (3, 4):
        raise ValueError(f"{path}: 'semantics' must be (X, Y, Z) or (T, X, Y, Z), got shape {sem.shape}")
    sem = _check_classes(path, "semantics", sem)
    grid = grid_for_shape(sem.shape[-3:], preset, path)
    masks = {k: (_check_mask(path, k, data[k], sem.shape) if k in data else None) for k in MASK_KEYS}
    return OccupancyFile(path, sem, masks["mask_lidar"], masks["mask_camera"], grid)


class SampleCameras(NamedTuple):
    K: np.ndarray            # (N, 3, 3) intrinsics, in pixels of the stored images
    cam_to_ego: np.ndarray   # (N, 4, 4) calibrated camera -> ego
    image_hw: tuple          # (H, W), taken as (2 cy, 2 cx) of the first camera


def find_labels(root, token: str):
    """Locate sample ``token`` in a dataset folder: ``(labels.npz path, SampleCameras | None)``.

    Uses ``rwref.data.occ3d`` (imported only now: it is optional for the viewer). If
    ``<root>/annotations.json`` exists, the sample's ``gt_path`` and cameras come from it
    (the image size is not stored there; it is taken as twice the principal point, exact
    for centred nuScenes-style intrinsics and only used to draw the frusta). Otherwise the
    Occ3D release layout ``<root>/gts/<scene name>/<token>/labels.npz`` is searched.
    """
    root = os.fspath(root)
    if not os.path.isdir(root):
        raise ValueError(f"{root}: not a folder (a dataset folder is needed with --token)")
    if not token or any(c in token for c in "/\\*?[]"):
        raise ValueError(f"--token: expected a sample token, got {token!r}")
    try:
        occ3d = importlib.import_module("rwref.data.occ3d")
    except ImportError as e:
        raise ValueError(f"{root}: reading a dataset folder needs rwref.data.occ3d, which is not "
                         f"available in this checkout ({e}); pass the labels.npz file instead") from None
    ann_path = os.path.join(root, "annotations.json")
    if os.path.isfile(ann_path) and hasattr(occ3d, "read_annotations"):
        try:
            ann = occ3d.read_annotations(ann_path)
        except (OSError, ValueError) as e:
            raise ValueError(f"{ann_path}: {e}") from None
        for samples in ann["scene_infos"].values():
            if token in samples:
                info = samples[token]
                path = os.path.join(root, *info["gt_path"].split("/"))
                if not os.path.isfile(path):
                    raise ValueError(f"{ann_path}: gt_path of token {token!r} is missing: {path}")
                return path, _cameras_from_info(occ3d, info)
        raise ValueError(f"{ann_path}: no sample with token {token!r}")
    hits = sorted(glob.glob(os.path.join(root, "gts", "*", token, "labels.npz")))
    if not hits:
        raise ValueError(f"{root}: no labels.npz for token {token!r} "
                         f"(no annotations.json, and no gts/<scene>/{token}/labels.npz)")
    if len(hits) > 1:
        raise ValueError(f"{root}: token {token!r} matches several files: {hits[:3]}")
    return hits[0], None


def _cameras_from_info(occ3d, info: dict):
    cams = info.get("camera_sensor") or {}
    if not cams:
        return None
    from ..data.transforms import transform_from_quat
    Ks, poses = [], []
    for name in sorted(cams):
        ci = cams[name]
        Ks.append(np.asarray(ci.get("intrinsics", ci.get("intrinsic")), dtype=np.float64))
        ext = ci["extrinsic"]
        poses.append(transform_from_quat(ext["rotation"], ext["translation"]))
    K = np.stack(Ks)
    hw = (2.0 * K[0, 1, 2], 2.0 * K[0, 0, 2])
    return SampleCameras(K, np.stack(poses), hw)
