"""A world-model run folder: its file names, its checkpoint's meta and the loader.

    model, meta = load_world_model("runs/world", TokenSet.load("runs/tokens"))

RUN_DIR (``train.py`` writes it, ``evaluate.evaluate_run`` reads it):

    checkpoint.npz   parameters, AdamW state, meta (``run_meta``: the preset, ``spec`` =
                     WorldModelSpec.to_meta(), the window sizes, lambda_ego and the
                     tokenizer's fingerprint, ``tokens_io.TokenSet.fingerprint``)
    metrics.json     the run's summary: losses, teacher-forced accuracies

The fingerprint ties a checkpoint to its tokenizer, so a checkpoint is never resumed or
evaluated with tokens from another one. The codebooks themselves are not model
parameters (they are frozen): they are taken from the token folder, after the
fingerprint check. The checkpoint is read by the loader all three stages share
(``rwref.core.stage_checkpoint``).
"""

from __future__ import annotations

import os

import numpy as np

from ..config import get_preset
from ..core.stage_checkpoint import StageCheckpoint, load_stage_model, read_stage_meta

from .model import WorldModel, WorldModelSpec
from .tokens_io import TokenSet, check_same_tokenizer

__all__ = ["CHECKPOINT_NAME", "METRICS_NAME", "MODEL_TAG", "CHECKPOINT_KIND", "run_meta",
           "read_run_meta", "load_world_model"]

CHECKPOINT_NAME = "checkpoint.npz"
METRICS_NAME = "metrics.json"
MODEL_TAG = "world"
CHECKPOINT_KIND = StageCheckpoint(MODEL_TAG, "a world-model", "spec", WorldModelSpec,
                                  "rwref train world")


def run_meta(tokens: TokenSet, preset_name: str, spec: WorldModelSpec, **extra) -> dict:
    """The checkpoint meta of a world-model run (what resume and evaluation check)."""
    preset = get_preset(preset_name)
    return {"model": MODEL_TAG, "preset": preset_name, "variant": tokens.variant,
            "tokenizer": tokens.fingerprint(), "spec": spec.to_meta(),
            # (not "history": TrainLoop stores the loss history under that key)
            "window_history": preset.data.history, "window_future": preset.data.future,
            "lambda_ego": preset.world.lambda_ego, **extra}


def read_run_meta(path) -> dict:
    """The meta of a world-model checkpoint (a ValueError for any other file)."""
    return read_stage_meta(path, CHECKPOINT_KIND)


def load_world_model(checkpoint, tokens: TokenSet):
    """Rebuild a trained world model; its codebooks come from ``tokens`` (checked).
    ``checkpoint``: RUN_DIR or RUN_DIR/checkpoint.npz. Returns (model, meta)."""
    path = os.path.join(checkpoint, CHECKPOINT_NAME) if os.path.isdir(checkpoint) else checkpoint

    def check_tokenizer(meta):
        if "tokenizer" not in meta:
            raise ValueError(f"checkpoint {path}: the meta lacks key 'tokenizer' (the "
                             f"fingerprint of the tokens it was trained on)")
        check_same_tokenizer(meta["tokenizer"], tokens.fingerprint(), f"the world model {path}",
                             f"token folder {tokens.root}")

    return load_stage_model(
        path, CHECKPOINT_KIND,
        lambda spec, meta: WorldModel(np.random.default_rng(0), tokens.codebooks, spec),
        check_tokenizer)
