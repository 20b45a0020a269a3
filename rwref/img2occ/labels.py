"""3D label generation: a trained Img2Occ writes Occ3D-format ``labels.npz`` for every sample.

    n = generate_labels("runs/img2occ/checkpoint.npz", "data/tiny", "labels/tiny")

Output layout (an Occ3D root, so it can stand in for the ground truth):

    OUT/gts/<scene_name>/<sample_token>/labels.npz    semantics, mask_lidar, mask_camera
    OUT/annotations.json                              the data's, restricted to the split
    OUT/img2occ_labels.json                           checkpoint, threshold, counts

Geometry. ``labels.npz`` is always at Occ3D's 0.4 m geometry (200 x 200 x 16).
The network predicts at the preset grid (0.8 m for ``tiny``), so every coarse
voxel is copied into its f x f x f block of fine voxels (nearest-neighbour
up-sampling, f = preset voxel / 0.4 m), except for the surface layers below.
Down-sampling such a file with the data's majority rule gives the coarse
prediction back exactly (a surface layer still holds f^2 of the block's f^3 voxels
and no other class).

Masks. There is no LiDAR at inference, so ``mask_lidar`` is set equal to
``mask_camera``; ``mask_camera`` marks the fine voxels whose centre lies in front
of some camera (z > 0.1 m) and projects inside its image: a frustum test, not
Occ3D's occlusion-aware ray casting (docs/paper-notes.md).

Surface layers. A flat class (the road, sidewalks, terrain) is one 0.4 m layer
thick; the run's calibration.json says which fine layer of a block holds it
(chosen from 2D labels, ``surface_layers.py``), and only that layer of its block
is written; the block's other layers are free. Runs without that entry, and
``surface_layers=False``, copy whole blocks.

Threshold: ``threshold`` if given, else the run's calibrated one
(RUN_DIR/calibration.json beside the checkpoint, chosen from 2D labels by
``calibrate.py``), else 0.5.

The set is atomic: it is built in a hidden folder beside OUT and renamed onto OUT
only when complete (an earlier label set there is replaced then, as a whole), so an
interrupted run leaves the old set or nothing, never a mix. OUT must not be, hold or
lie inside the data set or the checkpoint's run folder (the ground truth and the
model would be overwritten), and an existing OUT must be an earlier label set or
empty.
"""

from __future__ import annotations

import os
import shutil
import tempfile

import numpy as np

from ..config import OCC3D_GRID, get_preset
from ..data.occ3d import gt_relpath, read_annotations, write_labels_npz
from ..data.splits import annotation_split_fields, split_lists
from ..data.writers import finalize_dir
from ..core.atomic import atomic_write_json, check_replaceable_dir, is_inside
from .geometry import project_points, voxel_centres
from .inputs import prepare_inputs
from .predict import DEFAULT_THRESHOLD, predict_occupancy
from .previous_frame import with_previous_frame
from .run_files import load_img2occ, read_surface_layers, read_threshold
from .surface_layers import apply_surface_layers

__all__ = ["upsample_to_occ3d", "to_occ3d_grid", "occ3d_factor", "run_threshold", "camera_mask",
           "generate_labels", "MANIFEST"]

MANIFEST = "img2occ_labels.json"


def upsample_to_occ3d(classes: np.ndarray, factor: int) -> np.ndarray:
    """(X, Y, Z) -> (f X, f Y, f Z): each voxel copied into its f^3 block."""
    if factor < 1:
        raise ValueError(f"factor must be >= 1, got {factor}")
    out = classes
    for axis in range(3):
        out = np.repeat(out, factor, axis=axis)
    return np.ascontiguousarray(out)


_MASK_CACHE: dict = {}


def camera_mask(K: np.ndarray, cam_to_ego: np.ndarray, image_hw, grid=OCC3D_GRID) -> np.ndarray:
    """(X, Y, Z) uint8: 1 where a voxel centre is in front of and inside some camera image.

    Cached by the rig (a data set's samples usually share one rig).
    """
    key = (np.asarray(K, np.float64).tobytes(), np.asarray(cam_to_ego, np.float64).tobytes(),
           tuple(image_hw), grid)
    if key not in _MASK_CACHE:
        if len(_MASK_CACHE) > 4:
            _MASK_CACHE.clear()
        _MASK_CACHE[key] = _camera_mask(K, cam_to_ego, image_hw, grid)
    return _MASK_CACHE[key].copy()


def _camera_mask(K, cam_to_ego, image_hw, grid):
    H, W = image_hw
    pts = voxel_centres(grid).reshape(-1, 3)
    uv, z = project_points(pts, np.asarray(cam_to_ego, np.float64), np.asarray(K, np.float64))
    inside = (z > 0.1) & (uv[..., 0] >= 0) & (uv[..., 0] < W) & (uv[..., 1] >= 0) & (uv[..., 1] < H)
    return inside.any(axis=0).reshape(grid.shape).astype(np.uint8)


def run_threshold(run_dir, meta: dict, threshold: float | None = None) -> float:
    """The occupancy threshold of a run: ``threshold`` if given, else the run's
    calibration.json, else the one its options name, else DEFAULT_THRESHOLD."""
    thr = threshold
    if thr is None:
        thr = read_threshold(run_dir)
    if thr is None:
        thr = meta.get("options", {}).get("threshold") or DEFAULT_THRESHOLD
    return float(thr)


def occ3d_factor(spec) -> int:
    """How many 0.4 m Occ3D voxels a model voxel spans per axis; refuses a grid that
    does not up-sample to Occ3D's."""
    factor = int(round(spec.voxel_size / OCC3D_GRID.voxel_size))
    if (tuple(n * factor for n in spec.grid.shape) != OCC3D_GRID.shape
            or tuple(spec.range_min) != tuple(OCC3D_GRID.range_min)):
        raise ValueError(f"checkpoint grid {spec.grid.shape} at {spec.voxel_size} m "
                         f"does not up-sample to Occ3D's {OCC3D_GRID.shape}")
    return factor


def to_occ3d_grid(classes: np.ndarray, factor: int, layers=None) -> np.ndarray:
    """A preset-grid class grid at Occ3D's 0.4 m: each voxel copied into its f^3 block,
    then, with ``layers`` (17,), each flat class kept in its surface layer only."""
    sem = upsample_to_occ3d(classes, factor)
    return sem if layers is None else apply_surface_layers(sem, layers, factor)


def generate_labels(checkpoint, data_root, out_dir, split: str = "all",
                    threshold: float | None = None, progress: bool = True,
                    surface_layers: bool = True) -> int:
    """Write labels for every sample of ``split``; returns the number of files written.

    ``surface_layers=False`` copies every coarse voxel into its whole block, also
    for the flat classes (the rule before ``surface_layers.py``)."""
    from ..data.dataset import TinyDataset
    model, meta = load_img2occ(checkpoint)
    preset = get_preset(meta["preset"])
    run_dir = os.path.dirname(os.path.abspath(os.fspath(checkpoint)))
    layers = read_surface_layers(run_dir) if surface_layers else None
    thr = run_threshold(run_dir, meta, threshold)
    ds = TinyDataset(data_root, preset, split)
    factor = occ3d_factor(model.spec)
    ann = read_annotations(os.path.join(os.fspath(data_root), "annotations.json"))
    final = _checked_out_dir(out_dir, data_root, run_dir)
    out_dir = tempfile.mkdtemp(prefix="." + os.path.basename(final) + ".tmp-",
                               dir=os.path.dirname(final))
    os.chmod(out_dir, 0o755)
    try:
        written = _write_label_set(model, meta, ds, ann, thr, factor, layers, checkpoint,
                                   split, out_dir, progress)
        finalize_dir(out_dir, final)
    except BaseException:
        shutil.rmtree(out_dir, ignore_errors=True)
        raise
    return written


def _checked_out_dir(out_dir, data_root, run_dir) -> str:
    """The absolute OUT, after refusing the places a label set must not go."""
    out = os.path.abspath(os.fspath(out_dir))
    for what, folder in (("the data set", data_root), ("the checkpoint's run folder", run_dir)):
        if is_inside(out, folder) or is_inside(folder, out):
            raise ValueError(f"--out {out_dir} is, holds or lies inside {what} ({folder}); "
                             f"labels would overwrite it: write them to a folder of their own")
    check_replaceable_dir(out, out_dir, MANIFEST, "a label set")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    return out


def _write_label_set(model, meta, ds, ann, thr, factor, layers, checkpoint, split, out_dir,
                     progress) -> int:
    from tqdm import tqdm
    written = 0
    for i in tqdm(range(len(ds)), desc="labels", disable=not progress):
        name, _, rec = ds.index[i]
        images, K, c2e = ds.cameras(i)
        inputs = prepare_inputs(model.spec, images, K, c2e, model.dtype)
        inputs = with_previous_frame(inputs, ds, i, model.spec)     # stereo models
        pred, _ = predict_occupancy(model, inputs, thr)
        sem = to_occ3d_grid(pred, factor, layers)
        mask = camera_mask(K, c2e, model.spec.image_hw)
        write_labels_npz(os.path.join(out_dir, gt_relpath(name, rec.token)), sem, mask, mask)
        written += 1
    scenes = set(ds.scene_names)
    kept = {name: [s for s in names if s in scenes] for name, names in split_lists(ann).items()}
    out_ann = {**annotation_split_fields(kept),
               "scene_infos": {s: v for s, v in ann["scene_infos"].items() if s in scenes}}
    atomic_write_json(os.path.join(out_dir, MANIFEST),
                      {"checkpoint": os.path.abspath(os.fspath(checkpoint)),
                       "preset": meta["preset"], "threshold": thr, "split": split,
                       "surface_layers": None if layers is None else layers.tolist(),
                       "samples": written, "steps": meta.get("step")})
    atomic_write_json(os.path.join(out_dir, "annotations.json"), out_ann)
    return written
