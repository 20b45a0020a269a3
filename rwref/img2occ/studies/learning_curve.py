"""The learning curve of Img2Occ: label-rule mIoU against end-to-end training steps.

One training run of ``steps`` end-to-end steps (default: the last point) is stopped at each
point ``N`` of ``points``
(the resume is exact, so stopping changes nothing), its checkpoint is copied to
OUT/step_N/, the label rule of that copy is chosen the way a finished run chooses its own
(``train.write_calibration``: the threshold from 2D labels, the flat classes' surface
layers), labels are written for ``split`` and scored with ``rwref eval occ``'s metric
(Occ3D mIoU over classes 0-16 inside mask_camera, at 0.4 m).

Every point lies on the cosine schedule of the whole run: the point at 300 steps of a
3000-step curve still trains at nearly the peak learning rate, so it is not the model a
300-step run ends with (that run has decayed to the minimum by then). The curve says how
far more steps of this schedule carry the labels; a separate run per length says what
each budget buys.

    OUT/run/            the training run (checkpoint.npz, val_history.json, metrics.json)
    OUT/step_N/         the checkpoint at step N and its calibration.json
    OUT/labels_N/       its labels for ``split`` (gts/<scene>/<token>/labels.npz)
    OUT/curve.json      {"points": {N: {"miou", "iou_per_class", "iou_geometry", ...}}, ...}

Interrupted, it starts again where it stopped: finished points are kept, the training
resumes from OUT/run/checkpoint.npz.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, replace

import numpy as np

from ...config import get_preset
from ...core.atomic import atomic_path, atomic_write_json
from ...core.checkpoint import load_checkpoint
from ...eval.occupancy_metrics import geometry_iou
from ..run_files import CALIBRATION_NAME, CHECKPOINT_NAME, load_img2occ

__all__ = ["learning_curve", "parse_points", "CURVE_NAME"]

CURVE_NAME = "curve.json"


def parse_points(text: str) -> list[int]:
    """'300,1000,3000' -> [300, 1000, 3000]; refuses anything but increasing positive ints."""
    try:
        points = [int(p) for p in str(text).split(",") if p.strip()]
    except ValueError:
        raise ValueError(f"--points: expected comma-separated step counts, got {text!r}") from None
    if not points or any(p < 1 for p in points) or any(b <= a for a, b in zip(points, points[1:])):
        raise ValueError(f"--points: expected increasing step counts >= 1, got {text!r}")
    return points


def _run_step(checkpoint) -> int:
    """The step a run's checkpoint was saved at (0 when there is no checkpoint yet)."""
    if not os.path.isfile(checkpoint):
        return 0
    return int(load_checkpoint(checkpoint)[2]["step"])


def _snapshot(run_checkpoint, snap_dir, data_root, preset, threshold) -> str:
    """Copy the run's checkpoint into ``snap_dir`` and write its label rule beside it."""
    from ...data.dataset import TinyDataset
    from ..train import write_calibration
    os.makedirs(snap_dir, exist_ok=True)
    target = os.path.join(snap_dir, CHECKPOINT_NAME)
    with atomic_path(target) as tmp:
        shutil.copyfile(run_checkpoint, tmp)
    model, meta = load_img2occ(target)
    write_calibration(model, TinyDataset(data_root, preset, "train"), snap_dir,
                      int(meta["step"]), threshold)
    return target


def _resolved(opts, preset):
    """``opts`` with multi_frame None (the preset's K) replaced by that K, so that the curve
    records the K it trained with, as the run's meta does."""
    if opts.multi_frame is None:
        opts = replace(opts, multi_frame=preset.img2occ.multi_frame)
    return opts


def learning_curve(data_root, preset_name: str, out_dir, points, options=None,
                   split: str = "val", progress: bool = True, log=print,
                   steps: int | None = None) -> dict:
    """Train to each of ``points`` in turn and score the labels there; returns curve.json.

    ``options`` is a ``train.TrainOptions``; its ``steps`` is replaced by ``steps``, the
    length of the schedule, which defaults to the last point and may lie beyond it (a curve
    over the first part of a longer run, comparable point by point with the whole run's).
    """
    from ..evaluate import evaluate_occ
    from ..labels import generate_labels
    from ..train import TrainOptions, options_from_meta, train_img2occ
    points = parse_points(",".join(str(p) for p in points))
    steps = points[-1] if steps is None else int(steps)
    if steps < points[-1]:
        raise ValueError(f"--steps {steps} lies before the last of --points ({points[-1]})")
    preset = get_preset(preset_name)
    opts = _resolved(replace(options or TrainOptions(), steps=steps), preset)
    out_dir = os.fspath(out_dir)
    run_dir = os.path.join(out_dir, "run")
    run_ckpt = os.path.join(run_dir, CHECKPOINT_NAME)
    curve_path = os.path.join(out_dir, CURVE_NAME)
    curve = {"preset": preset_name, "split": split, "options": asdict(opts), "points": {}}
    if os.path.isfile(curve_path):
        with open(curve_path) as f:
            old = json.load(f)
        # a curve begun before an option existed holds the value that option defaults to
        old_opts = (asdict(_resolved(options_from_meta(old), preset))
                    if isinstance(old.get("options"), dict) else None)
        if old_opts != curve["options"] or old.get("split") != split:
            raise ValueError(f"{curve_path} holds a curve with other options or split; "
                             f"use another --out folder")
        curve = old
    os.makedirs(out_dir, exist_ok=True)

    for n in points:
        if str(n) in curve["points"]:
            continue
        snap_dir = os.path.join(out_dir, f"step_{n:05d}")
        snap_ckpt = os.path.join(snap_dir, CHECKPOINT_NAME)
        calibration = os.path.join(snap_dir, CALIBRATION_NAME)
        if not (os.path.isfile(snap_ckpt) and os.path.isfile(calibration)):   # both, or again
            done = _run_step(run_ckpt)
            if done > n:
                raise ValueError(f"{run_ckpt} is at step {done}, past the point {n} whose "
                                 f"snapshot is missing; use another --out folder")
            train_img2occ(data_root, preset_name, run_dir, opts, progress=progress,
                          stop_after=n - done, log=log)
            _snapshot(run_ckpt, snap_dir, data_root, preset, opts.threshold)
        labels_dir = os.path.join(out_dir, f"labels_{n:05d}")
        generate_labels(snap_ckpt, data_root, labels_dir, split, progress=progress)
        res = evaluate_occ(labels_dir, data_root, split)
        with open(calibration) as f:
            threshold = json.load(f)["threshold"]
        curve["points"][str(n)] = {
            "miou": float(res["miou"]),
            "iou_per_class": [None if not np.isfinite(x) else float(x) for x in res["ious"]],
            "iou_geometry": geometry_iou(np.asarray(res["conf"]), empty=0.0),
            "threshold": float(threshold), "samples": int(res["samples"])}
        atomic_write_json(curve_path, curve)
        if progress:
            log(f"[learning curve] step {n}: {split} mIoU {100 * res['miou']:.2f} "
                f"({res['samples']} samples, threshold {threshold:g})")
    return curve
