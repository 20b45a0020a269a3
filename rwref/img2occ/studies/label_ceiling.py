"""How far can the 2D labels of one frame, or of a few frames, carry a 3D score?

``carve.source_study`` found that one frame's 2D labels carved perfectly (the LiDAR
depth and class of every supervised pixel, ``carve.carve``) reach 26.99 Occ3D mIoU on the
tiny val split, below issue 5's target of 30. Two things limit that number, and this
module measures both, using the 2D labels and camera poses only (the 3D ground truth
only to score):

* **the grid.** Img2Occ predicts on its preset's grid (tiny: 0.8 m) and ``rwref labels
  generate`` up-samples to Occ3D's 0.4 m. Carving straight into the 0.4 m grid shows what
  the coarse grid costs.
* **one sweep.** Occ3D's ground truth is built from many LiDAR sweeps; one frame's labels
  mark only the surfaces that frame sees. Carving the labels of frames t-k .. t+k of the
  same scene into frame t's grid adds what the neighbours saw. A neighbour's pixel at
  camera depth d lands in frame t's ego frame through

      p_t = E_t^-1 E_s C_s p_cam(d)      (E: ego -> global of a frame, C: camera -> ego)

  Only the static classes (``STATIC_CLASSES``: barrier, traffic cone and the flat and
  static background) come from the neighbours, since a moving object is elsewhere at
  time s. The dynamic ones come from frame t alone.

Issue 5 allows "adjacent-frame labels for static classes" in training (``rwref data
labels2d --aggregate K`` draws them into frame t's cameras); this is the ceiling such
labels would give if carved perfectly. Not part of the paper: a diagnostic
(docs/results.md, Table 1; ``rwref eval label-ceiling``).
"""

from __future__ import annotations

import os

import numpy as np

from ...data.classes import OCC3D_CLASSES
from ...data.splits import check_split_name
from .carve import carve

__all__ = ["STATIC_CLASSES", "neighbour_frames", "frames_to_frame", "label_ceiling"]

STATIC_CLASSES = tuple(OCC3D_CLASSES.index(n) for n in (
    "barrier", "traffic_cone", "driveable_surface", "other_flat", "sidewalk", "terrain",
    "manmade", "vegetation"))


def neighbour_frames(i: int, scene_range: tuple, k: int) -> list:
    """Sample indices t-k .. t+k of sample i's scene (clipped to the scene), i first."""
    if k < 0:
        raise ValueError(f"frames: expected k >= 0, got {k}")
    start, end = scene_range
    if not start <= i < end:
        raise ValueError(f"sample {i} is not in its scene's range [{start}, {end})")
    return [i] + [s for s in range(max(start, i - k), min(end, i + k + 1)) if s != i]


def frames_to_frame(ego_to_global_t: np.ndarray, ego_to_global_s: np.ndarray,
                    cam_to_ego_s: np.ndarray) -> np.ndarray:
    """(V, 4, 4) camera -> ego frame of t for the cameras of frame s: E_t^-1 E_s C_s."""
    rel = np.linalg.inv(np.asarray(ego_to_global_t, np.float64)) @ np.asarray(
        ego_to_global_s, np.float64)
    return rel[None] @ np.asarray(cam_to_ego_s, np.float64)


def _static_only(labels: np.ndarray, mask: np.ndarray) -> np.ndarray:
    return mask & np.isin(labels, STATIC_CLASSES)


def label_ceiling(checkpoint, data_root, split: str = "val", frames=(0, 2), progress=True):
    """Score perfect carvings of the 2D labels for each k in ``frames``, on the run's grid
    (up-sampled with its surface layers, as ``rwref labels generate`` does) and on the
    0.4 m Occ3D grid. -> {"samples", "rows": {name: {"miou", "ious"}}}.

    ``checkpoint`` supplies only the grid, the preset and the surface layers; the model is
    not run."""
    from tqdm import tqdm

    from ...config import OCC3D_GRID, get_preset
    from ...data.dataset import TinyDataset
    from ...data.occ3d import read_annotations, read_labels_npz
    from ...eval.occupancy_metrics import ConfusionMatrix, occ3d_miou
    from ..inputs import load_2d_sample
    from ..labels import occ3d_factor, to_occ3d_grid
    from ..run_files import load_img2occ, read_surface_layers
    check_split_name(split)
    frames = sorted({int(k) for k in frames})
    if not frames or frames[0] < 0:
        raise ValueError(f"frames: expected k >= 0 values, got {frames}")
    model, meta = load_img2occ(checkpoint)
    layers = read_surface_layers(os.path.dirname(os.path.abspath(os.fspath(checkpoint))))
    grid, factor = model.spec.grid, occ3d_factor(model.spec)
    ds = TinyDataset(data_root, get_preset(meta["preset"]), split)
    if len(ds) == 0:
        raise ValueError(f"{data_root}: the {split} split has no samples")
    ann = read_annotations(os.path.join(os.fspath(data_root), "annotations.json"))
    names = [(k, g) for k in frames for g in ("run grid", "0.4 m")]
    confs = {n: ConfusionMatrix() for n in names}
    cache = {}                                   # sample -> its labels, poses (one scene)
    for i in tqdm(range(len(ds)), desc="label ceiling", disable=not progress):
        name, _, rec = ds.index[i]
        if any(ds.index[j][0] != name for j in cache):
            cache.clear()                        # a new scene: drop the last one's frames
        for s in neighbour_frames(i, ds.scene_ranges[name], frames[-1]):
            if s not in cache:
                _, K, c2e, t = load_2d_sample(model.spec, ds, s, model.dtype)
                cache[s] = (K, c2e, ds.ego_to_global(s), t.depth.astype(np.float64),
                            t.labels, t.mask & (t.depth > 0))
        gt = read_labels_npz(os.path.join(os.fspath(data_root),
                                          ann["scene_infos"][name][rec.token]["gt_path"]))
        e2g_t = cache[i][2]
        for k in frames:
            parts = []
            for s in neighbour_frames(i, ds.scene_ranges[name], k):
                K, c2e, e2g_s, depth, labels, valid = cache[s]
                if s != i:                       # a neighbour: its static pixels, moved to t
                    valid = _static_only(labels, valid)
                    c2e = frames_to_frame(e2g_t, e2g_s, c2e)
                parts.append((depth, np.where(valid, labels, 0), valid, K, c2e))
            d, c, v, Ks, c2es = (np.concatenate([p[j] for p in parts]) for j in range(5))
            coarse = carve(d, c, v, Ks, c2es, grid)
            confs[(k, "run grid")].update(gt.semantics, to_occ3d_grid(coarse, factor, layers),
                                          gt.mask_camera)
            confs[(k, "0.4 m")].update(gt.semantics, carve(d, c, v, Ks, c2es, OCC3D_GRID),
                                       gt.mask_camera)
    rows = {}
    for (k, g), cm in confs.items():
        miou, ious = occ3d_miou(cm.conf)
        label = (f"LiDAR depth + classes, frame t only, {g}" if k == 0 else
                 f"LiDAR depth + classes, frames t-{k}..t+{k} (static), {g}")
        rows[label] = {"miou": float(miou), "ious": ious, "k": k, "grid": g}
    return {"samples": len(ds), "rows": rows}
