"""Training Img2Occ with 2D labels only (Eq. 7), with periodic validation and exact resume.

    result = train_img2occ("data/tiny", "tiny", "runs/img2occ", steps=300, seed=0)

First, unless RUN_DIR already holds the end-to-end checkpoint, the image encoder
warms up alone for ``encoder_steps`` steps on the 2D terms L_dn + L_s2d
(``pretrain.py``; RUN_DIR/encoder_checkpoint.npz, resumable; 0 skips it).

One step: draw a training sample with the run's ``np.random.Generator``, render
all six cameras, and take the default objective

    L = L_sem + L_dep (Eq. 6-7)  +  1 L_dn + 1 L_md + 1 L_s2d   (rwref's auxiliary terms
        on the same 2D labels, ``auxiliary_losses.py``; L_sem class-weighted "inv_sqrt";
        L_term is off by default: it hurt in docs/results.md's one-extra-at-a-time table;
        L_md, the scale-aware depth term, is on: Eq. 6 is blind to the depth's scale)

(every auxiliary weight 0, class_weights "none" and encoder_steps 0 is Eq. 7 alone:
``rwref train img2occ --paper-loss``). With ``multi_frame`` K > 0 the Gaussians of the sample are also rendered into
the cameras of the keyframes t-K .. t+K of its scene and scored with Eq. 6-7 against
their own 2D labels, moving objects masked: + ``neighbour_weight`` L_nb
(``multiframe.py``; K is the preset's by default: 2 at tiny and paper, 0 at smoke,
where K = 0 is the current frame alone). With ``stereo``
(``rwref train img2occ --stereo``) the model is the stereo one (``ModelSpec.stereo``,
``stereo_head.py``): every sample's inputs, in training, validation and calibration,
carry its previous keyframe (``previous_frame.py``); a resumed run keeps the stereo
setting of its checkpoint's spec (``run_spec``). Then
backward to every parameter, clip the global gradient norm to 1, AdamW (weight decay
on conv / linear weights) with a cosine schedule and a short warm-up
(``config.IMG2OCC_SCHEDULE``). ``rwref.nn.training.TrainLoop`` does the progress bar,
the checkpoints (RUN_DIR/checkpoint.npz, written only when every parameter is finite)
and the exact resume (parameters, AdamW state, step, loss history and the generator's
state).

Validation runs every ``val_every`` steps on a fixed, evenly spaced subset of the
val split: the predicted occupancy (``predict.py``) against the 3D ground truth
at the preset grid inside mask_camera, Occ3D mIoU. The occupancy threshold is
first chosen on two training samples from their 2D labels (``calibrate.py``);
the final choice (four samples) is written to RUN_DIR/calibration.json, which
``rwref labels generate`` reads, together with the surface layers of the flat
classes (``surface_layers.py``, from the 2D labels of eight training samples).
The 3D labels are never used for training, for the threshold or for the layers.
The run is cut into chunks of ``val_every`` steps; each chunk ends with a checkpoint,
so validation always sees the parameters of a saved step.
RUN_DIR/val_history.json collects the validation results (keyed by step, so a
resumed run overwrites rather than duplicates them). The run folder's files and their
readers: ``run_files.py``.

Class weights for L_sem (the default "inv_sqrt": w_c = 1 / sqrt(frequency of class
c among the labelled pixels of up to 32 training samples), normalised to mean 1
over the classes present and clipped to [0.25, 4]). Adjacent-frame labels for
static classes come from the data: ``rwref data labels2d DIR --aggregate K``
precomputes them and the dataset reads that cache.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, replace

import numpy as np

from ..config import IMG2OCC_SCHEDULE, OCC3D_GRID, cosine_schedule, get_preset
from ..eval.occupancy_metrics import ConfusionMatrix, geometry_iou, occ3d_miou
from ..core.atomic import atomic_write_json
from ..core.checkpoint import load_checkpoint
from ..nn.optim import AdamW, decays_weight
from ..nn.training import TrainLoop
from .inputs import IGNORE, prepare_sample
from .previous_frame import with_previous_frame
from .model import Img2Occ, ModelSpec
from .objective import Img2OccObjective
from .multiframe import load_neighbours
from .calibrate import calibrate_threshold
from .pretrain import warmup_encoder
from .surface_layers import calibrate_surface_layers
from .predict import predict_occupancy
from .run_files import (CALIBRATION_NAME, CHECKPOINT_NAME, METRICS_NAME, MODEL_TAG, VAL_NAME,
                        read_threshold)

__all__ = ["TrainOptions", "train_img2occ", "prepare_step_inputs", "class_weights_from_labels",
           "validate", "write_calibration", "options_from_meta", "objective_from_options",
           "run_spec"]


@dataclass
class TrainOptions:
    steps: int | None = None         # default: the preset's img2occ.steps
    lr: float | None = None          # default: the preset's img2occ.lr
    seed: int = 0
    val_every: int = 50
    val_samples: int = 8
    checkpoint_every: int = 25
    class_weights: str = "inv_sqrt"  # "none" | "inv_sqrt"
    depth_weight: float = 1.0        # L_dep of Eq. 7
    # rwref's auxiliary terms (auxiliary_losses.py); all 0 (and class_weights "none") = Eq. 7 alone
    depth_net_weight: float = 1.0    # L_dn, the lifting's depth distribution
    metric_depth_weight: float = 1.0  # L_md, the rendered depth's relative error (frame t)
    termination_weight: float = 0.0   # L_term, the spread of the ray termination (off: it hurt)
    sem2d_weight: float = 1.0        # L_s2d, 2D semantics of the image features
    free_space_weight: float = 0.0   # L_fs, the mean opacity of the seen voxels
    encoder_steps: int | None = None  # 2D warm-up of the encoder (pretrain.py); None: preset's
    weight_decay: float = 0.01
    warmup: int = IMG2OCC_SCHEDULE.warmup_min   # warm-up steps of the cosine schedule
    threshold: float | None = None   # None: calibrate it from 2D labels (calibrate.py)
    # Eq. 6-7 on the keyframes t-K .. t+K too (multiframe.py); 0 = the current frame only,
    # None = the preset's (2 at tiny and paper, 0 at smoke)
    multi_frame: int | None = None
    neighbour_weight: float = 1.0    # weight of L_nb, the neighbour keyframes' term
    neighbour_metric_depth_weight: float = 0.0   # L_md on the neighbour cameras too (in L_nb)
    # the temporal stereo depth head (ModelSpec.stereo, stereo_head.py): a model option
    stereo: bool = False


# The fields a run's meta may lack (older runs) and the value those runs trained with.
_OLD_RUN_VALUES = {"multi_frame": 0, "neighbour_weight": 1.0, "stereo": False,
                   "neighbour_metric_depth_weight": 0.0}


def options_from_meta(meta: dict) -> TrainOptions:
    """The TrainOptions of a checkpoint's meta (its "options" dict). A run made before a
    field existed trained without it: such fields take that old behaviour (multi_frame 0);
    keys this version does not know are ignored."""
    stored = dict(meta.get("options") or {})
    fields = TrainOptions.__dataclass_fields__
    values = {k: v for k, v in stored.items() if k in fields}
    for k, old in _OLD_RUN_VALUES.items():
        values.setdefault(k, old)
    return TrainOptions(**values)


def class_weights_from_labels(dataset, max_samples: int = 32, num_channels: int = 18):
    """(18,) inverse-sqrt-frequency weights over the labelled pixels (see module docstring)."""
    counts = np.zeros(num_channels, np.int64)
    n = min(len(dataset), max_samples)
    for i in np.linspace(0, len(dataset) - 1, n).astype(int):
        sem = dataset.labels2d(int(i))[1]
        lab = sem[sem != IGNORE]
        counts += np.bincount(lab, minlength=num_channels)[:num_channels]
    w = np.zeros(num_channels)
    present = counts > 0
    if present.any():
        w[present] = 1.0 / np.sqrt(counts[present] / counts.sum())
        w[present] /= w[present].mean()
    return np.clip(w, 0.25, 4.0) * present


def run_spec(preset, opts: TrainOptions, old_meta: dict | None = None):
    """(ModelSpec, TrainOptions) of a run: the preset's sizes and ``opts.stereo``. Resuming
    (``old_meta``: the checkpoint's meta), the checkpoint's spec decides ``stereo`` (a meta
    written before the field existed: monocular), and the options returned say so; asking
    for ``stereo`` on a monocular checkpoint is a ValueError (the model would change)."""
    stereo = bool(opts.stereo)
    if old_meta is not None:
        old = bool((old_meta.get("spec") or {}).get("stereo", False))
        if stereo and not old:
            raise ValueError("the checkpoint holds a monocular run (stereo=False), this run "
                             "asks for --stereo; use another --out folder")
        stereo = old
    return ModelSpec.from_preset(preset, stereo=stereo), replace(opts, stereo=stereo)


def validate(model: Img2Occ, dataset, indices, threshold: float) -> dict:
    """Occ3D mIoU at the preset grid (mask_camera) over ``indices`` of ``dataset``."""
    conf = ConfusionMatrix()
    for i in indices:
        s = dataset[int(i)]
        inputs, _ = prepare_sample(s, model.spec, model.dtype)
        inputs = with_previous_frame(inputs, dataset, int(i), model.spec)
        pred, _ = predict_occupancy(model, inputs, threshold)
        conf.update(s.occ, pred, s.mask_camera)
    miou, ious = occ3d_miou(conf.conf)
    return {"miou": miou, "ious": [None if not np.isfinite(x) else float(x) for x in ious],
            "iou_geometry": geometry_iou(conf.conf, empty=0.0), "samples": len(indices)}


def write_calibration(model: Img2Occ, train, out_dir, step: int,
                      threshold: float | None = None) -> None:
    """RUN_DIR/calibration.json, the label rule of the model at ``step``: the occupancy
    threshold chosen from the 2D labels of 4 training samples (or ``threshold`` as given)
    and each flat class's surface layer in its 0.4 m block (surface_layers.py)."""
    if threshold is None:
        tau, scores = calibrate_threshold(model, train, num_samples=4)
    else:
        tau, scores = float(threshold), {}
    factor = int(round(model.spec.voxel_size / OCC3D_GRID.voxel_size))
    layers = calibrate_surface_layers(train, model.spec, factor)
    atomic_write_json(os.path.join(out_dir, CALIBRATION_NAME),
                      {"threshold": tau, "scores": scores, "step": int(step),
                       "rule": "first hit within one voxel of the LiDAR depth",
                       "surface_layers": layers})


def prepare_step_inputs(dataset, i: int, spec, multi_frame: int, dtype):
    """What one training step of sample i reads: (Img2OccInputs with the previous keyframe
    when the model has the stereo head, Img2OccTargets, the neighbours t-K .. t+K or None
    at K = 0)."""
    inputs, targets = prepare_sample(dataset[i], spec, dtype)
    inputs = with_previous_frame(inputs, dataset, i, spec)
    neighbours = load_neighbours(dataset, i, spec, multi_frame, dtype) if multi_frame else None
    return inputs, targets, neighbours


def objective_from_options(model: Img2Occ, opts: TrainOptions, class_weights=None):
    """The training objective of ``opts`` (class weights passed in, or none)."""
    return Img2OccObjective(model, class_weights, opts.depth_weight, opts.depth_net_weight,
                            opts.metric_depth_weight, opts.termination_weight, opts.sem2d_weight,
                            free_space_weight=opts.free_space_weight,
                            neighbour_weight=opts.neighbour_weight,
                            neighbour_metric_depth_weight=opts.neighbour_metric_depth_weight)


def train_img2occ(data_root, preset_name: str, out_dir, options: TrainOptions | None = None,
                  progress: bool = True, stop_after: int | None = None, log=print,
                  train_set=None, val_set=None) -> dict:
    """Train (or resume) and return the metrics dict also written to RUN_DIR/metrics.json.

    ``stop_after`` stops after that many more steps (tests of the resume).
    ``train_set`` / ``val_set`` (TinyDataset-like) skip reading ``data_root``.
    """
    from ..data.dataset import TinyDataset
    opt_ = options or TrainOptions()
    preset = get_preset(preset_name)
    if opt_.multi_frame is None:           # the run's meta records the K it trained with
        opt_ = replace(opt_, multi_frame=preset.img2occ.multi_frame)
    steps = preset.img2occ.steps if opt_.steps is None else int(opt_.steps)
    if steps < 1:
        raise ValueError(f"--steps must be >= 1, got {steps}")
    if opt_.class_weights not in ("none", "inv_sqrt"):
        raise ValueError(f"class_weights: expected 'none' or 'inv_sqrt', got {opt_.class_weights!r}")
    if int(opt_.multi_frame) != opt_.multi_frame or opt_.multi_frame < 0:
        raise ValueError(f"multi_frame: expected an integer K >= 0, got {opt_.multi_frame!r}")
    for name in ("neighbour_weight", "neighbour_metric_depth_weight"):
        if not getattr(opt_, name) >= 0:
            raise ValueError(f"{name}: expected a weight >= 0, got {getattr(opt_, name)!r}")
    train = train_set if train_set is not None else TinyDataset(data_root, preset, "train")
    val = val_set if val_set is not None else TinyDataset(data_root, preset, "val")
    if len(train) == 0:
        raise ValueError(f"{data_root}: the train split has no samples")
    os.makedirs(out_dir, exist_ok=True)
    ckpt = os.path.join(out_dir, CHECKPOINT_NAME)
    old = None
    if os.path.isfile(ckpt):               # a clear message before the shape comparison
        _, _, old = load_checkpoint(ckpt)
        for key, want in (("model", MODEL_TAG), ("preset", preset_name)):
            if old.get(key) != want:
                raise ValueError(f"{ckpt} holds a run with {key}={old.get(key)!r}, this run has "
                                 f"{key}={want!r}; use another --out folder")
        old_opts = options_from_meta(old)      # the objective must not change on resume
        keys = (("multi_frame", "neighbour_weight", "neighbour_metric_depth_weight")
                if opt_.multi_frame else ("multi_frame",))
        for key in keys:
            if getattr(old_opts, key) != getattr(opt_, key):
                raise ValueError(f"{ckpt} holds a run with {key}={getattr(old_opts, key)!r}, "
                                 f"this run has {key}={getattr(opt_, key)!r}; use another "
                                 f"--out folder")
    asked_stereo = bool(opt_.stereo)
    try:
        spec, opt_ = run_spec(preset, opt_, old)
    except ValueError as exc:
        raise ValueError(f"{ckpt}: {exc}") from None
    if opt_.stereo and not asked_stereo and progress:
        log(f"{ckpt} holds a stereo run: resuming it with the stereo depth head")

    model = Img2Occ(np.random.default_rng(opt_.seed), spec, np.float32)
    weights = (class_weights_from_labels(train).astype(np.float32)
               if opt_.class_weights == "inv_sqrt" else None)
    objective = objective_from_options(model, opt_, weights)
    peak = preset.img2occ.lr if opt_.lr is None else float(opt_.lr)
    enc_steps = preset.img2occ.encoder_steps if opt_.encoder_steps is None else opt_.encoder_steps
    if enc_steps < 0:
        raise ValueError(f"encoder_steps must be >= 0, got {enc_steps}")
    if enc_steps and not os.path.isfile(ckpt):   # a resumed run has its encoder in ckpt
        warmup_encoder(model, train, out_dir, int(enc_steps), peak, opt_.seed, weights,
                       opt_.weight_decay, progress, decay=decays_weight)
    optimizer = AdamW(model.params, lr=peak, weight_decay=opt_.weight_decay, decay=decays_weight)
    sched = cosine_schedule(peak, steps, IMG2OCC_SCHEDULE, warmup_steps=opt_.warmup)
    meta = {"model": MODEL_TAG, "preset": preset_name, "spec": spec.to_meta(),
            "options": asdict(opt_), "total_steps": steps,
            "class_weights": None if weights is None else weights.tolist()}
    loop = TrainLoop(model.params, optimizer, sched.lr_at, ckpt, steps,
                     checkpoint_every=opt_.checkpoint_every, meta=meta, progress=progress)
    val_path = os.path.join(out_dir, VAL_NAME)
    val_hist = {}
    if os.path.isfile(val_path):
        with open(val_path) as f:
            val_hist = json.load(f)
    n_val = min(opt_.val_samples, len(val))
    val_idx = np.linspace(0, len(val) - 1, n_val).astype(int) if n_val else np.array([], int)
    timing = {"steps": 0, "seconds": 0.0}

    def step_fn(step, rng):
        t0 = time.perf_counter()
        i = int(rng.integers(len(train)))
        inputs, targets, neighbours = prepare_step_inputs(train, i, spec, opt_.multi_frame,
                                                          model.dtype)
        values, _, maps, cache = objective.run(inputs, targets, neighbours)
        _, grads = objective.backward(1.0, cache)
        timing["steps"] += 1
        timing["seconds"] += time.perf_counter() - t0
        return values.total, grads, {"sem": values.sem, "dep": values.dep, "dn": values.dn,
                                     "md": values.md, "term": values.term, "s2d": values.s2d,
                                     "fs": values.fs, "nb": values.nb,
                                     "gauss": float(maps.num_gaussians.mean())}

    rng = np.random.default_rng([opt_.seed, 1])
    loop.try_resume(rng)
    if loop.step and progress:
        log(f"resuming from {ckpt} at step {loop.step}/{steps}")
    budget = None if stop_after is None else int(stop_after)
    while loop.step < steps and (budget is None or budget > 0):
        chunk = opt_.val_every - loop.step % opt_.val_every
        if budget is not None:
            chunk = min(chunk, budget)
            budget -= chunk
        loop.run(step_fn, rng, stop_after=chunk)
        if n_val and (loop.step % opt_.val_every == 0 or loop.step == steps):
            tau = opt_.threshold
            if tau is None:
                tau, _ = calibrate_threshold(model, train, num_samples=2)
            res = validate(model, val, val_idx, tau)
            res["threshold"] = tau
            val_hist[str(loop.step)] = res
            atomic_write_json(val_path, val_hist)
            if progress:
                log(f"[img2occ] step {loop.step}/{steps}: loss {loop.history[-1]:.4f}  "
                    f"val mIoU {100 * res['miou']:.2f}  geometry IoU "
                    f"{100 * res['iou_geometry']:.2f} at threshold {tau:g} "
                    f"({res['samples']} samples)")
    if loop.step == steps:                   # finished: choose the labels' threshold
        write_calibration(model, train, out_dir, loop.step, opt_.threshold)
    metrics = {"preset": preset_name, "steps": loop.step, "total_steps": steps,
               "loss_history": loop.history, "val": val_hist,
               "seconds_per_step_this_run": timing["seconds"] / max(timing["steps"], 1),
               "checkpoint": os.path.abspath(ckpt), "options": asdict(opt_),
               "encoder_warmup_steps": int(enc_steps),
               "threshold": read_threshold(out_dir)}
    atomic_write_json(os.path.join(out_dir, METRICS_NAME), metrics)
    return metrics
