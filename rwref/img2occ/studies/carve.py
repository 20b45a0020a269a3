"""Where Img2Occ's 3D errors come from: carving 2D depth and classes into the grid.

A pixel of camera v with a depth d (camera z) and a class c back-projects to one
ego-frame point, on the ray through the pixel's centre (u + 0.5, v + 0.5):

    p_cam = (d (u + 0.5 - cx) / fx,  d (v + 0.5 - cy) / fy,  d),    p_ego = T_cam->ego p_cam

and the voxel holding that point gets one vote for c. A voxel with votes takes the
class with the most (ties go to the lower class), every other voxel is free (17).
This is "surface carving": only the surfaces the pixels see are marked.

``source_study`` uses it to split Img2Occ's error into its depth part and its class
part. It carves the same pixels four ways, the pixels the 2D labels supervise (a
LiDAR point inside the grid), and scores each result like Table 1:

    depth    rendered (Eq. 4, D / alpha)  or the LiDAR depth of the 2D labels
    classes  rendered (argmax of Eq. 5)   or the LiDAR class of the 2D labels

It also scores the label rule itself (``predict.occupancy_from_volume``, the density
threshold) on the same samples. This reproduces ``rwref labels generate`` followed by
``rwref eval occ`` exactly (a test checks it). "LiDAR depth + LiDAR classes" is
what one frame's 2D supervision could give if it were carved perfectly. It uses the
3D ground truth only to score. Not part of the paper: a diagnostic
(docs/results.md, Table 1).
"""

from __future__ import annotations

import os

import numpy as np

from ...config import GridConfig
from ...data.classes import FREE
from ...data.splits import check_split_name
from ...core.checks import check_array

__all__ = ["backproject", "vote_classes", "carve", "source_study", "SOURCES"]

NUM_CLASSES = 17          # the semantic classes 0..16; 17 is free
MIN_ALPHA = 1e-6          # D / alpha only where the ray is not (nearly) empty
SOURCES = ("rendered depth + rendered classes", "LiDAR depth + rendered classes",
           "rendered depth + LiDAR classes", "LiDAR depth + LiDAR classes")


def backproject(depth: np.ndarray, K: np.ndarray, cam_to_ego: np.ndarray) -> np.ndarray:
    """(H, W) camera depths -> (H, W, 3) ego-frame points through the pixel centres."""
    dims = check_array("depth", depth, ("H", "W"))
    check_array("K", K, (3, 3))
    check_array("cam_to_ego", cam_to_ego, (4, 4))
    H, W = dims["H"], dims["W"]
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    d = depth.astype(np.float64)
    cam = np.stack([d * (u - K[0, 2]) / K[0, 0], d * (v - K[1, 2]) / K[1, 1], d], axis=-1)
    return cam @ cam_to_ego[:3, :3].T + cam_to_ego[:3, 3]


def vote_classes(points: np.ndarray, classes: np.ndarray, grid: GridConfig) -> np.ndarray:
    """(P, 3) ego points with (P,) classes 0..16 -> (X, Y, Z) uint8 grid (17 = no vote).
    Points outside the grid are ignored."""
    dims = check_array("points", points, ("P", 3))
    if classes.shape != (dims["P"],) or classes.dtype.kind not in "iu":
        raise ValueError(f"classes: expected ({dims['P']},) integers, got {classes.dtype} "
                         f"{classes.shape}")
    if classes.size and (classes.min() < 0 or classes.max() >= NUM_CLASSES):
        raise ValueError(f"classes: values must lie in 0..{NUM_CLASSES - 1}, got "
                         f"[{classes.min()}, {classes.max()}]")
    shape = np.array(grid.shape)
    idx = np.floor((points - np.array(grid.range_min)) / grid.voxel_size).astype(np.int64)
    inside = np.all((idx >= 0) & (idx < shape), axis=1)
    votes = np.zeros((NUM_CLASSES,) + grid.shape, np.int32)
    idx, cls = idx[inside], classes[inside].astype(np.int64)
    np.add.at(votes, (cls, idx[:, 0], idx[:, 1], idx[:, 2]), 1)
    winner = np.argmax(votes, axis=0)            # the first maximum: ties -> lower class
    return np.where(votes.sum(axis=0) > 0, winner, FREE).astype(np.uint8)


def carve(depths, classes, valid, Ks, cams_to_ego, grid: GridConfig) -> np.ndarray:
    """Carve V cameras: depths (V, H, W), classes (V, H, W) in 0..16 where ``valid``
    (V, H, W) bool, Ks (V, 3, 3), cams_to_ego (V, 4, 4) -> (X, Y, Z) uint8."""
    dims = check_array("depths", depths, ("V", "H", "W"))
    if classes.shape != depths.shape or valid.shape != depths.shape:
        raise ValueError(f"classes {classes.shape} and valid {valid.shape} must match depths "
                         f"{depths.shape}")
    check_array("Ks", Ks, ("V", 3, 3), dims)
    check_array("cams_to_ego", cams_to_ego, ("V", 4, 4), dims)
    pts = [backproject(depths[v], Ks[v], cams_to_ego[v])[valid[v]] for v in range(dims["V"])]
    cls = [classes[v][valid[v]] for v in range(dims["V"])]
    return vote_classes(np.concatenate(pts), np.concatenate(cls).astype(np.int64), grid)


def _rendered_depth(maps):
    a = maps.alpha.astype(np.float64)
    return np.where(a > MIN_ALPHA, maps.depth / np.maximum(a, MIN_ALPHA), 0.0)


def source_study(checkpoint, data_root, split: str = "val", progress: bool = True) -> dict:
    """Score the four carvings and the density rule of a trained Img2Occ on ``split``.

    -> {"samples": n, "threshold", "rules": {name: {"miou", "ious" (18,)}}, "per_class"},
    rule names ``SOURCES`` and "density rule (rwref labels generate)". Scored as ``rwref
    eval occ`` scores labels: at 0.4 m with the run's surface layers, classes 0..16,
    inside mask_camera. "per_class" (17 entries, over the supervised pixels of each
    LiDAR class): "pixels", "class_agreement" (rendered class = LiDAR class),
    "median_rel_depth_error" and "within_10pct" of the rendered depth."""
    from tqdm import tqdm

    from ...config import get_preset
    from ...data.dataset import TinyDataset
    from ...data.occ3d import read_annotations, read_labels_npz
    from ...eval.occupancy_metrics import ConfusionMatrix, occ3d_miou
    from ..inputs import load_2d_sample, prepare_inputs
    from ..previous_frame import with_previous_frame
    from ..labels import occ3d_factor, run_threshold, to_occ3d_grid
    from ..predict import occupancy_from_volume
    from ..run_files import load_img2occ, read_surface_layers
    check_split_name(split)
    model, meta = load_img2occ(checkpoint)
    run_dir = os.path.dirname(os.path.abspath(os.fspath(checkpoint)))
    layers = read_surface_layers(run_dir)
    thr = run_threshold(run_dir, meta)            # as `rwref labels generate` reads it
    grid, factor = model.spec.grid, occ3d_factor(model.spec)
    ds = TinyDataset(data_root, get_preset(meta["preset"]), split)
    ann = read_annotations(os.path.join(os.fspath(data_root), "annotations.json"))
    density = "density rule (rwref labels generate)"
    confs = {name: ConfusionMatrix() for name in SOURCES + (density,)}
    pixels = np.zeros(NUM_CLASSES, np.int64)          # per LiDAR class, supervised pixels:
    agree = np.zeros(NUM_CLASSES, np.int64)           # the rendered class is the LiDAR one
    rel_err = [[] for _ in range(NUM_CLASSES)]        # |D/alpha - d| / d
    for i in tqdm(range(len(ds)), desc="carve", disable=not progress):
        name, _, rec = ds.index[i]
        images, K, c2e, targets = load_2d_sample(model.spec, ds, i, model.dtype)
        inputs = with_previous_frame(prepare_inputs(model.spec, images, K, c2e, model.dtype),
                                     ds, i, model.spec)          # stereo models
        (vout, maps), _ = model.forward(inputs)
        r_depth, l_depth = _rendered_depth(maps), targets.depth.astype(np.float64)
        r_cls = np.argmax(maps.semantic[..., :NUM_CLASSES], axis=-1)   # the free channel aside
        l_cls = targets.labels
        valid = targets.mask                       # supervised pixels: LiDAR class 0..16
        for c in range(NUM_CLASSES):
            sel = valid & (l_cls == c)
            pixels[c] += int(sel.sum())
            agree[c] += int((sel & (r_cls == c)).sum())
            rel_err[c].append(np.abs(r_depth[sel] - l_depth[sel]) / l_depth[sel])
        preds = {SOURCES[0]: (r_depth, r_cls), SOURCES[1]: (l_depth, r_cls),
                 SOURCES[2]: (r_depth, l_cls), SOURCES[3]: (l_depth, l_cls)}
        grids = {k: carve(d, np.where(valid, c, 0), valid & (d > 0), K, c2e, grid)
                 for k, (d, c) in preds.items()}
        grids[density] = occupancy_from_volume(vout.density_logit, vout.sem_logits, vout.count,
                                               thr)
        gt = read_labels_npz(os.path.join(os.fspath(data_root),
                                          ann["scene_infos"][name][rec.token]["gt_path"]))
        for k, g in grids.items():
            confs[k].update(gt.semantics, to_occ3d_grid(g, factor, layers), gt.mask_camera)
    if len(ds) == 0:
        raise ValueError(f"{data_root}: the {split} split has no samples")
    rules = {}
    for k, cm in confs.items():
        miou, ious = occ3d_miou(cm.conf)
        rules[k] = {"miou": float(miou), "ious": ious}
    errs = [np.concatenate(e) for e in rel_err]
    per_class = {"pixels": pixels.tolist(),
                 "class_agreement": [float(a / p) if p else None for a, p in zip(agree, pixels)],
                 "median_rel_depth_error": [float(np.median(e)) if e.size else None
                                            for e in errs],
                 "within_10pct": [float(np.mean(e < 0.1)) if e.size else None for e in errs]}
    return {"samples": len(ds), "threshold": thr, "rules": rules, "per_class": per_class}
