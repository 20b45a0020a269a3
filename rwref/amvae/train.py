"""Training the tokenizer (stage 1, Eq. 19 with the VQ terms of Eq. 15-16).

    metrics = train_tokenizer("data/tiny", "tiny", "amvae", "runs/amvae", steps=400, seed=0)

One step: draw a batch of training samples with the run's ``np.random.Generator``,
forward, backward, clip the global gradient norm to 1, AdamW (weight decay on
conv/linear weights only) with a cosine schedule (``config.VAE_SCHEDULE``).
``rwref.nn.training.TrainLoop`` does progress, periodic checkpoints
(RUN_DIR/checkpoint.npz) and exact resume; the checkpoint's meta carries the variant,
preset and the full TokenizerConfig (the encoder and trunk options included), so
``run_files.load_tokenizer`` rebuilds the model from the file alone; a checkpoint
written before an option existed loads with the behaviour it was trained with
(``TokenizerConfig.from_meta``). metrics.json also records the parameter counts
(``model.parameter_counts``). Codebook usage (perplexity, dead codes) is shown on the
progress bar and, over the whole training set, written to RUN_DIR/metrics.json at the
end. Dead-code restart (move unused codes onto random latents of the batch) is optional
and off by default.
"""

from __future__ import annotations

import os
import time

import numpy as np

from ..config import VAE_SCHEDULE, cosine_schedule, get_preset
from ..core.atomic import atomic_write_json
from ..core.checkpoint import load_checkpoint
from ..nn.optim import AdamW, decays_weight
from ..nn.training import TrainLoop

from .codebooks import codebook_stats, init_codebooks_from_latents
from .data import load_occupancy
from .model import SceneTokenizer, parameter_counts
from .quantizer import codebook_usage, restart_dead_codes
# The checkpoint's loader lives in run_files.py; it is importable from here too.
from .run_files import CHECKPOINT_NAME, METRICS_NAME, MODEL_TAG, load_tokenizer
from .tokenizer_config import TokenizerConfig
from .variants import get_variant

__all__ = ["train_tokenizer", "load_tokenizer"]


def _check_resumable(ckpt: str, variant: str, preset_name: str, cfg: TokenizerConfig) -> None:
    """A run folder's checkpoint must be of this variant, preset and size to resume it."""
    _, _, meta = load_checkpoint(ckpt)
    if meta.get("model") != MODEL_TAG:
        raise ValueError(f"{ckpt} is not a tokenizer checkpoint (model={meta.get('model')!r}); "
                         "choose another --out")
    for key, want in (("variant", variant), ("preset", preset_name)):
        if meta.get(key) != want:
            raise ValueError(f"{ckpt} was trained with {key}={meta.get(key)!r}, this run asks "
                             f"for {key}={want!r}; choose another --out to start a new run")
    old = meta.get("tokenizer", {})
    if old:                                  # read it as a checkpoint load would
        try:
            old = TokenizerConfig.from_meta(old).to_meta()
        except ValueError as exc:
            raise ValueError(f"checkpoint {ckpt}: {exc}; choose another --out") from None
    diff = {k: (old.get(k), v) for k, v in cfg.to_meta().items() if old.get(k) != v}
    if diff:
        raise ValueError(f"{ckpt} was trained with other tokenizer sizes "
                         + ", ".join(f"{k}={a} (this run: {b})" for k, (a, b) in diff.items())
                         + "; choose another --out to start a new run")


def train_tokenizer(data_root, preset_name: str, variant: str, out_dir, steps: int | None = None,
                    seed: int = 0, batch_size: int | None = None, lr: float | None = None,
                    overrides: dict | None = None, latent_channels: int | None = None,
                    restart_dead: int = 0, checkpoint_every: int = 50, progress: bool = True,
                    stop_after: int | None = None, train_set=None) -> dict:
    """Train one variant; returns the metrics dict also written to RUN_DIR/metrics.json.

    ``overrides`` replace TokenizerConfig fields (downsample, codebook_size, ...);
    ``latent_channels`` sets G D (Table 4). ``restart_dead`` > 0 restarts dead codes
    every that many steps. ``train_set`` (an OccupancySet) skips reading ``data_root``.
    """
    get_variant(variant)
    preset = get_preset(preset_name)
    cfg = TokenizerConfig.from_preset(preset, latent_channels=latent_channels, **(overrides or {}))
    steps = preset.vae.steps if steps is None else int(steps)
    if steps < 1:
        raise ValueError(f"--steps must be >= 1, got {steps}")
    batch = preset.vae.batch if batch_size is None else int(batch_size)
    train = train_set if train_set is not None else load_occupancy(data_root, preset, "train")
    if tuple(train.occ.shape[1:]) != cfg.grid:
        raise ValueError(f"training grids {train.occ.shape[1:]} do not match the preset's "
                         f"{cfg.grid}")
    ckpt = os.path.join(out_dir, CHECKPOINT_NAME)
    if os.path.exists(ckpt):
        _check_resumable(ckpt, variant, preset_name, cfg)
    # built before the run folder exists, so a setting it refuses leaves nothing behind
    model = SceneTokenizer(np.random.default_rng(seed), cfg, variant)
    os.makedirs(out_dir, exist_ok=True)
    peak = preset.vae.lr if lr is None else float(lr)
    opt = AdamW(model.params, lr=peak, weight_decay=0.01, decay=decays_weight)
    sched = cosine_schedule(peak, steps, VAE_SCHEDULE)
    meta = {"model": MODEL_TAG, "variant": variant, "preset": preset_name,
            "tokenizer": cfg.to_meta(), "seed": seed, "batch": batch, "lr": peak}
    loop = TrainLoop(model.params, opt, sched.lr_at, ckpt, steps,
                     checkpoint_every=checkpoint_every, meta=meta, progress=progress)
    usage_log = []

    def step_fn(step, rng):
        pick = rng.choice(len(train), size=min(batch, len(train)), replace=False)
        loss, cache = model.forward(train.occ[pick])
        _, grads = model.backward(1.0, cache)
        stats = codebook_stats(model, cache.indices)
        if restart_dead and step > 0 and step % restart_dead == 0:
            for name in model.codebook_names:
                groups = [g for g, n in enumerate(model.assignment) if n == name]
                counts = codebook_usage(cache.indices[:, groups], cfg.codebook_size).counts
                latents = cache.vq.v[:, groups].reshape(-1, cfg.code_dim)
                restart_dead_codes(model.params[name], counts, latents, rng)
        usage_log.append({"step": step, **{f"{k}.{s}": v[s] for k, v in stats.items()
                                           for s in ("perplexity", "dead")}})
        logs = {"ppl": float(np.mean([v["perplexity"] for v in stats.values()])),
                "dead": float(sum(v["dead"] for v in stats.values()))}
        return loss, grads, logs

    init_codebooks_from_latents(model, train.occ[:batch * 4], np.random.default_rng([seed, 1]))
    t0 = time.perf_counter()
    # run() resumes from RUN_DIR/checkpoint.npz if it exists (rng state included).
    history = loop.run(step_fn, np.random.default_rng(seed), stop_after=stop_after)
    seconds = time.perf_counter() - t0
    done = max(len(usage_log), 1)            # steps taken by this process

    full = model.tokens_batched(train.occ)
    metrics = {"variant": variant, "preset": preset_name, "tokenizer": cfg.to_meta(),
               "parameter_counts": parameter_counts(model),
               "seed": seed, "batch": batch, "steps": loop.step, "total_steps": steps,
               "loss_history": history, "final_loss": history[-1] if history else None,
               "train_seconds_this_run": seconds, "seconds_per_step": seconds / done,
               "codebook_usage_train": codebook_stats(model, full),
               "usage_log_this_run": usage_log,
               "checkpoint": os.path.abspath(ckpt)}
    atomic_write_json(os.path.join(out_dir, METRICS_NAME), metrics)
    return metrics
