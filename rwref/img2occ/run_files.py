"""An Img2Occ run folder: its file names, its checkpoint and what training wrote beside it.

    model, meta = load_img2occ("runs/img2occ/checkpoint.npz")
    tau = read_threshold("runs/img2occ")          # None before the run has finished

RUN_DIR (``train.py`` writes it, ``rwref labels generate`` and the diagnostics read it):

    checkpoint.npz           parameters, AdamW state, meta (``model`` "img2occ", the
                             preset, ``spec`` = ModelSpec.to_meta(), the TrainOptions)
    encoder_checkpoint.npz   the 2D warm-up of the image encoder (``pretrain.py``)
    calibration.json         the occupancy threshold and the surface layers of the flat
                             classes, chosen from 2D labels when the run finishes
    val_history.json         validation per step;  metrics.json  the run's summary

The checkpoint is read by the loader all three stages share
(``rwref.core.stage_checkpoint``).
"""

from __future__ import annotations

import json
import os

import numpy as np

from ..core.stage_checkpoint import StageCheckpoint, load_stage_model
from .model import Img2Occ, ModelSpec

__all__ = ["CHECKPOINT_NAME", "CALIBRATION_NAME", "VAL_NAME", "METRICS_NAME", "MODEL_TAG",
           "CHECKPOINT_KIND", "load_img2occ", "read_threshold", "read_surface_layers"]

CHECKPOINT_NAME = "checkpoint.npz"
CALIBRATION_NAME = "calibration.json"
VAL_NAME = "val_history.json"
METRICS_NAME = "metrics.json"
MODEL_TAG = "img2occ"
CHECKPOINT_KIND = StageCheckpoint(MODEL_TAG, "an Img2Occ", "spec", ModelSpec,
                                  "rwref train img2occ")


def load_img2occ(path, dtype=np.float32):
    """Rebuild a trained model from its checkpoint. Returns (model, meta)."""
    return load_stage_model(path, CHECKPOINT_KIND,
                            lambda spec, meta: Img2Occ(np.random.default_rng(0), spec, dtype))


def read_threshold(run_dir):
    """The calibrated threshold of a finished run (RUN_DIR/calibration.json), or None."""
    path = os.path.join(os.fspath(run_dir), CALIBRATION_NAME)
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        return float(json.load(f)["threshold"])


def read_surface_layers(run_dir):
    """The (17,) surface layers of a finished run (``surface_layers.py``), or None when
    RUN_DIR/calibration.json has none (runs made before they existed)."""
    path = os.path.join(os.fspath(run_dir), CALIBRATION_NAME)
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        entry = json.load(f).get("surface_layers")
    return None if entry is None else np.asarray(entry["layers"], np.int64)
