"""Runs of the world model from folders: train from a token export, evaluate a checkpoint.

    train_run(tokens_dir, data_dir, "tiny", run_dir, steps=None, seed=0)
    evaluate_run(checkpoint, tokens_dir, data_dir, out_md, camera_tokens_dir=None)

A run folder holds ``checkpoint.npz`` (params, AdamW state, meta) and ``metrics.json``.
The meta records the preset, the model spec, the window sizes and the tokenizer's
fingerprint (``tokens_io.TokenSet.fingerprint``), so a checkpoint is never resumed or
evaluated with tokens from another tokenizer. The codebooks themselves are not model
parameters (they are frozen): they are taken from the token folder, after the
fingerprint check.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

from rwref.config import get_preset
from rwref.core.stage_checkpoint import StageCheckpoint, load_stage_model, read_stage_meta
from rwref.nn.atomic import atomic_write_json, atomic_write_text

from .model import WorldModel, WorldModelSpec
from .tokens_io import TokenSet, check_same_tokenizer
from .training import teacher_forced_accuracy, train_world
from .windows import load_sequences, token_windows

__all__ = ["CHECKPOINT_NAME", "METRICS_NAME", "MODEL_TAG", "DEFAULT_BATCH", "run_meta", "train_run",
           "load_world_model", "evaluate_run"]

CHECKPOINT_NAME = "checkpoint.npz"
METRICS_NAME = "metrics.json"
MODEL_TAG = "world"
DEFAULT_BATCH = {"smoke": 2, "tiny": 2, "paper": 1}
CHECKPOINT_KIND = StageCheckpoint(MODEL_TAG, "a world-model", "spec", WorldModelSpec,
                                  "rwref train world")


def _dataset(data_dir, preset, split):
    from rwref.data.dataset import TinyDataset
    return TinyDataset(data_dir, preset, split)


def _read_meta(path) -> dict:
    return read_stage_meta(path, CHECKPOINT_KIND)


def run_meta(tokens: TokenSet, preset_name: str, spec: WorldModelSpec, **extra) -> dict:
    """The checkpoint meta of a world-model run (what resume and evaluation check)."""
    preset = get_preset(preset_name)
    return {"model": MODEL_TAG, "preset": preset_name, "variant": tokens.variant,
            "tokenizer": tokens.fingerprint(), "spec": spec.to_meta(),
            # (not "history": TrainLoop stores the loss history under that key)
            "window_history": preset.data.history, "window_future": preset.data.future,
            "lambda_ego": preset.world.lambda_ego, **extra}


def train_run(tokens_dir, data_dir, preset_name: str, run_dir, steps: int | None = None,
              seed: int = 0, batch_size: int | None = None, lr: float | None = None,
              progress: bool = True, checkpoint_every: int = 50, stop_after: int | None = None) -> dict:
    """Train (or resume) the world model on exported tokens. Returns the metrics dict."""
    preset = get_preset(preset_name)
    H, F = preset.data.history, preset.data.future
    tokens = TokenSet.load(tokens_dir)
    tokens.check_preset(preset_name)
    seqs = load_sequences(_dataset(data_dir, preset, "train"), H, F)
    windows = token_windows(tokens, seqs)
    spec = WorldModelSpec.from_preset(preset)
    cfg = preset.world
    steps = cfg.steps if steps is None else steps
    lr = cfg.lr if lr is None else lr
    batch_size = DEFAULT_BATCH.get(preset_name, 2) if batch_size is None else batch_size
    os.makedirs(run_dir, exist_ok=True)
    ckpt = os.path.join(run_dir, CHECKPOINT_NAME)
    meta = run_meta(tokens, preset_name, spec, seed=seed, batch_size=batch_size, lr=lr)
    meta["tokens_dir"] = os.path.abspath(tokens_dir)
    if os.path.isfile(ckpt):
        old = _read_meta(ckpt)
        check_same_tokenizer(old["tokenizer"], meta["tokenizer"], f"the run {run_dir}",
                             f"token folder {tokens_dir}")
        if old["spec"] != meta["spec"] or old.get("preset") != preset_name:
            raise ValueError(f"run {run_dir} was started with preset {old.get('preset')!r} and "
                             f"spec {old['spec']}; this command asks for {preset_name!r} and "
                             f"{meta['spec']}. Use another --out to start a new run")
    model = WorldModel(np.random.default_rng(seed), tokens.codebooks, spec)
    t0 = time.time()
    history, loop = train_world(model, windows, steps, lr, cfg.lambda_ego,
                                np.random.default_rng([seed, 1]), batch_size=batch_size,
                                checkpoint_path=ckpt, checkpoint_every=checkpoint_every, meta=meta,
                                progress=progress, stop_after=stop_after)
    metrics = {"steps": loop.step, "train_windows": len(windows), "seconds_this_call": time.time() - t0,
               "loss_first": history[0] if history else None,
               "loss_last": history[-1] if history else None,
               "train_teacher_forced": teacher_forced_accuracy(model, windows),
               "copy_last_token_accuracy": float((windows.indices[:, 1:] ==
                                                  windows.indices[:, :-1]).mean())}
    try:     # held-out teacher-forced numbers, when the token folder covers the val split
        val = token_windows(tokens, load_sequences(_dataset(data_dir, preset, "val"), H, F))
        metrics["val_teacher_forced"] = teacher_forced_accuracy(model, val)
        metrics["val_copy_last_token_accuracy"] = float((val.indices[:, 1:] ==
                                                         val.indices[:, :-1]).mean())
    except ValueError as exc:
        metrics["val_teacher_forced"] = f"skipped: {exc}"
    atomic_write_json(os.path.join(run_dir, METRICS_NAME), metrics)
    return metrics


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


def evaluate_run(checkpoint, tokens_dir, data_dir, out_md, camera_tokens_dir=None,
                 vae_checkpoint=None, split: str = "val", max_windows: int | None = None,
                 batch: int = 4, progress: bool = True, decoder=None,
                 forecast_classes: str = "0-16", collision_box: str = "stp3") -> dict:
    """Tables 2 and 3 for a trained model; writes ``out_md`` and ``out_md``.json.
    ``forecast_classes`` / ``collision_box``: the metric switches of ``evaluate_world``."""
    from .decoding import load_decoder
    from .evaluate import evaluate_world, format_tables
    tokens = TokenSet.load(tokens_dir)
    model, meta = load_world_model(checkpoint, tokens)
    preset = get_preset(meta["preset"])
    tokens.check_preset(meta["preset"])
    dec = decoder if decoder is not None else load_decoder(tokens, vae_checkpoint)
    sources = {"3d-occ": (tokens, dec)}
    labels = {"3d-occ": "3D-Occ"}
    if camera_tokens_dir is not None:
        cam = TokenSet.load(camera_tokens_dir)
        check_same_tokenizer(tokens.fingerprint(), cam.fingerprint(), f"token folder {tokens_dir}",
                             f"camera token folder {camera_tokens_dir}")
        sources["camera"] = (cam, dec)
        labels["camera"] = "Camera"
    seqs = load_sequences(_dataset(data_dir, preset, split), meta["window_history"],
                           meta["window_future"])
    results = evaluate_world(model, seqs, sources, batch=batch, max_windows=max_windows,
                             progress=progress, forecast_classes=forecast_classes,
                             collision_box=collision_box)
    results["checkpoint"] = os.path.abspath(checkpoint)
    results["split"] = split
    text = format_tables(results, labels)
    atomic_write_text(out_md, text + "\n")
    atomic_write_json(os.path.splitext(out_md)[0] + ".json", json.loads(json.dumps(results)))
    return results
