"""A tokenizer run folder: its file names and its checkpoint.

    model, meta = load_tokenizer("runs/amvae/checkpoint.npz")

RUN_DIR (``train.py`` writes it; ``rwref eval vae``, ``rwref tokens export`` and the world
model's decoder read it):

    checkpoint.npz   parameters, AdamW state, meta (``model`` "vae", the variant, the
                     preset, ``tokenizer`` = TokenizerConfig.to_meta(), seed, batch, lr)
    metrics.json     the run's summary: loss history, parameter counts, codebook usage

The checkpoint is read by the loader all three stages share
(``rwref.core.stage_checkpoint``); a checkpoint written before an option of the
TokenizerConfig existed loads with the behaviour it was trained with
(``tokenizer_config.LEGACY_VALUES``).
"""

from __future__ import annotations

import numpy as np

from ..core.stage_checkpoint import StageCheckpoint, load_stage_model

from .model import SceneTokenizer
from .tokenizer_config import TokenizerConfig

__all__ = ["CHECKPOINT_NAME", "METRICS_NAME", "MODEL_TAG", "CHECKPOINT_KIND", "load_tokenizer"]

CHECKPOINT_NAME = "checkpoint.npz"
METRICS_NAME = "metrics.json"
MODEL_TAG = "vae"
CHECKPOINT_KIND = StageCheckpoint(MODEL_TAG, "a tokenizer", "tokenizer", TokenizerConfig,
                                  "rwref train vae")


def load_tokenizer(path, expect_variant: str | None = None):
    """Rebuild a trained tokenizer from its checkpoint. Returns (model, meta).
    ``expect_variant``: refuse a checkpoint of another variant."""
    def check_variant(meta):
        variant = meta.get("variant")
        if expect_variant is not None and variant != expect_variant:
            raise ValueError(f"checkpoint {path} was trained as variant {variant!r}, but "
                             f"variant {expect_variant!r} was asked for")

    return load_stage_model(
        path, CHECKPOINT_KIND,
        lambda cfg, meta: SceneTokenizer(np.random.default_rng(0), cfg, meta.get("variant")),
        check_variant)
