"""``rwref eval occ``: Occ3D-style evaluation of predicted labels against the ground truth.

    res = evaluate_occ("labels/tiny", "data/tiny", split="val")         # Table 1 layout

For every sample of the data's split, the prediction
``PRED/gts/<scene>/<token>/labels.npz`` is compared with the data's ground truth
(``annotations.json`` -> ``gt_path``): one confusion matrix over all samples,
restricted to the ground truth's ``mask_camera``; IoU per class and mIoU =
nanmean over classes 0..16 (``rwref.eval.occupancy_metrics``).

``grid="occ3d"`` (default) compares at the files' 0.4 m geometry. ``grid="preset"``
first down-samples prediction and ground truth to a preset grid with the data's
own rule (``rwref.data.occ3d.labels_at_preset``: non-free majority, "any" masks),
which is the resolution a coarse model predicts at: up-sampled 0.8 m voxels
cannot reproduce a 0.4 m thin road layer, so the two numbers differ.
"""

from __future__ import annotations

import json
import os

from ..config import get_preset
from ..data.axis_order import AxisOrderTally
from ..data.occ3d import gt_relpath, labels_at_preset, read_annotations, read_labels_npz
from ..data.splits import check_split_name, split_scenes
from ..eval.occupancy_metrics import ConfusionMatrix, occ3d_miou
from ..eval.paper_tables import WHY_DIFFERENT, paper_occupancy_rows
from ..eval.tables import occupancy_table

__all__ = ["evaluate_occ", "table_markdown"]


def evaluate_occ(pred_root, data_root, split: str = "val", grid: str = "occ3d",
                 preset: str | None = None) -> dict:
    """-> {"miou", "ious" (18,), "conf" (18, 18), "samples", "grid"}."""
    check_split_name(split)
    if grid not in ("occ3d", "preset"):
        raise ValueError(f"grid must be 'occ3d' or 'preset', got {grid!r}")
    if grid == "preset" and preset is None:
        raise ValueError("grid='preset' needs a preset name (--preset smoke|tiny|paper)")
    p = get_preset(preset) if preset is not None else None
    data_root, pred_root = os.fspath(data_root), os.fspath(pred_root)
    if not os.path.isdir(pred_root):
        raise FileNotFoundError(f"prediction folder not found: {pred_root}")
    check_label_set(pred_root)
    ann = read_annotations(os.path.join(data_root, "annotations.json"))
    scenes = split_scenes(ann, split, os.path.join(data_root, "annotations.json"))
    conf = ConfusionMatrix()
    axes = AxisOrderTally()   # a set written [y, x, z] has the same shape (axis_order.py)
    n = 0
    for scene in scenes:
        for token, info in ann["scene_infos"][scene].items():
            gt = read_labels_npz(os.path.join(data_root, info["gt_path"]))
            pred_path = os.path.join(pred_root, gt_relpath(scene, token))
            if not os.path.isfile(pred_path):
                raise FileNotFoundError(f"no prediction for sample {token} of scene {scene}: "
                                        f"{pred_path} is missing (run `rwref labels generate`)")
            pred = read_labels_npz(pred_path)
            axes.add(pred.semantics, gt.semantics, gt.mask_camera)
            if grid == "preset":
                gt, pred = labels_at_preset(gt, p), labels_at_preset(pred, p)
            conf.update(gt.semantics, pred.semantics, gt.mask_camera)
            n += 1
    if n == 0:
        raise ValueError(f"{data_root}: the {split} split has no samples")
    axes.check(f"{pred_root}: the {split} predictions")
    miou, ious = occ3d_miou(conf.conf)
    return {"miou": miou, "ious": ious, "conf": conf.conf, "samples": n, "grid": grid}


def check_label_set(root: str) -> None:
    """A folder written by ``rwref labels generate`` must hold exactly the files its
    manifest counts: anything else is a mixed or partial set (labels.py makes sets
    atomically; a folder from elsewhere, or edited by hand, may not be one)."""
    from .labels import MANIFEST
    path = os.path.join(root, MANIFEST)
    if not os.path.isfile(path):
        return                       # not made by labels generate (e.g. the ground truth)
    with open(path) as f:
        try:
            manifest = json.load(f)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: broken JSON ({e})") from None
    files = sum(1 for _, _, names in os.walk(os.path.join(root, "gts")) for n in names
                if n == "labels.npz")
    if files != manifest.get("samples"):
        raise ValueError(f"{root}: its {MANIFEST} counts {manifest.get('samples')} label files "
                         f"but the folder holds {files}: a mixed or partial label set "
                         f"(generate it again into an empty folder)")


def table_markdown(result: dict, method: str = "rwref Img2Occ", paper: bool = True) -> str:
    """The Table 1 row (values in %) for one evaluation; with ``paper``, the paper's
    2D-supervised rows beneath it and the line that says why they differ."""
    rows = [{"method": method, "gt": "2D", "miou": result["miou"], "ious": result["ious"]}]
    if not paper:
        return occupancy_table(rows)
    return occupancy_table(rows + paper_occupancy_rows()) + "\n\n" + WHY_DIFFERENT
