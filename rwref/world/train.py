"""Stage-2 training of the world model (Eq. 20) with a frozen tokenizer.

    train_run(tokens_dir, data_dir, "tiny", run_dir, steps=None, seed=0)   # `rwref train world`

``train_run`` reads the token export and the data set's ego poses into windows
(``windows.py``), resumes RUN_DIR/checkpoint.npz when it exists (same preset, spec and
tokenizer; the run folder: ``run_files.py``) and writes RUN_DIR/metrics.json.
``train_world`` trains on windows in memory. One optimiser step:

    batch  = B windows of T frames drawn uniformly (with replacement)
    inp, tgt = teacher_forcing(batch)                          frames 0..T-2 in, 1..T-1 out
    out    = model.forward(inp)                                 all T-1 frames at once
    L      = world_loss_forward(out, tgt)                       Eq. 20, ``losses.py``
    grads  = model.backward(world_loss_backward(1, .))          by hand, reverse order
    AdamW step (decay on weight matrices only), cosine learning rate with warm-up
    (``config.WORLD_SCHEDULE``)

The loop itself (progress bar, periodic atomic checkpoints, exact resume including
the random state, Ctrl-C) is the shared ``rwref.nn.training.TrainLoop``. Stage 1
(Eq. 19, the tokenizer) is trained by ``rwref train vae``; here its codebooks are
frozen inputs.
"""

from __future__ import annotations

import os
import time

import numpy as np

from ..config import WORLD_SCHEDULE, cosine_schedule, get_preset
from ..core.atomic import atomic_write_json
from ..nn.optim import AdamW, decays_weight
from ..nn.training import TrainLoop

from .losses import teacher_forcing, world_loss_backward, world_loss_forward
from .model import WorldModel, WorldModelSpec
from .run_files import CHECKPOINT_NAME, METRICS_NAME, read_run_meta, run_meta
from .tokens_io import TokenSet, check_same_tokenizer
from .windows import TrainingWindows, load_sequences, token_windows

__all__ = ["train_run", "loss_and_grads", "make_optimizer", "train_world",
           "teacher_forced_accuracy"]


def loss_and_grads(model, batch: dict, lambda_ego: float):
    """Teacher-forced forward, Eq. 20, backward. Returns (WorldLossParts, grads, outputs)."""
    dtype = model.params["head.W"].dtype
    inp, tgt = teacher_forcing(batch["indices"], batch["prev_disp"].astype(dtype), batch["valid"])
    out, cache = model.forward(inp["indices"], inp["prev_disp"])
    parts, lcache = world_loss_forward(out["logits"], out["disp"], tgt["indices"], tgt["disp"],
                                       lambda_ego, target_valid=tgt["valid"],
                                       kernel=model.spec.kernel)
    d = world_loss_backward(1.0, lcache)
    _, grads = model.backward({"logits": d["dlogits"], "disp": d["ddisp"]}, cache)
    return parts, grads, out


def make_optimizer(model, lr: float, weight_decay: float = 0.01) -> AdamW:
    return AdamW(model.params, lr=lr, weight_decay=weight_decay, decay=decays_weight)


def train_world(model, windows: TrainingWindows, steps: int, lr: float, lambda_ego: float,
                rng: np.random.Generator, batch_size: int = 2, checkpoint_path=None,
                checkpoint_every: int = 50, meta: dict | None = None, progress: bool = True,
                stop_after: int | None = None):
    """Run (or resume) ``steps`` AdamW steps. Returns (loss history, TrainLoop)."""
    if steps < 1 or batch_size < 1:
        raise ValueError(f"train_world: steps and batch_size must be >= 1, got {steps}, {batch_size}")
    opt = make_optimizer(model, lr)
    schedule = cosine_schedule(lr, steps, WORLD_SCHEDULE)

    def step_fn(step, step_rng):
        which = step_rng.integers(0, len(windows), size=batch_size)
        parts, grads, _ = loss_and_grads(model, windows.batch(which), lambda_ego)
        return parts.total, grads, {"tok": parts.tokens, "ego_m": parts.ego}

    loop = TrainLoop(model.params, opt, schedule.lr_at, checkpoint_path, steps,
                     checkpoint_every=checkpoint_every, meta=dict(meta or {"model": "world"}),
                     progress=progress)
    history = loop.run(step_fn, rng, stop_after=stop_after)
    return history, loop


def teacher_forced_accuracy(model, windows: TrainingWindows, batch_size: int = 8) -> dict:
    """Token accuracy of argmax(logits[t]) against frame t+1, and the mean ego distance (m)."""
    correct = total = 0
    dist = []
    dtype = model.params["head.W"].dtype
    for s in range(0, len(windows), batch_size):
        b = windows.batch(np.arange(s, min(s + batch_size, len(windows))))
        inp, tgt = teacher_forcing(b["indices"], b["prev_disp"].astype(dtype), b["valid"])
        out, _ = model.forward(inp["indices"], inp["prev_disp"])
        pred = out["logits"].argmax(-1)                                # (B, T-1, h, w, G)
        correct += int((pred == tgt["indices"].transpose(0, 1, 3, 4, 2)).sum())
        total += pred.size
        dist.append(np.linalg.norm(out["disp"] - tgt["disp"], axis=-1)[tgt["valid"]])
    d = np.concatenate(dist)
    return {"token_accuracy": correct / max(total, 1),
            "ego_l2": float(d.mean()) if d.size else float("nan")}


def _dataset(data_dir, preset, split):
    from ..data.dataset import TinyDataset
    return TinyDataset(data_dir, preset, split)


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
    batch_size = cfg.batch if batch_size is None else batch_size
    os.makedirs(run_dir, exist_ok=True)
    ckpt = os.path.join(run_dir, CHECKPOINT_NAME)
    meta = run_meta(tokens, preset_name, spec, seed=seed, batch_size=batch_size, lr=lr)
    meta["tokens_dir"] = os.path.abspath(tokens_dir)
    if os.path.isfile(ckpt):
        old = read_run_meta(ckpt)
        check_same_tokenizer(old["tokenizer"], meta["tokenizer"], f"the run {run_dir}",
                             f"token folder {tokens_dir}")
        if old.get("spec") != meta["spec"] or old.get("preset") != preset_name:
            raise ValueError(f"run {run_dir} was started with preset {old.get('preset')!r} and "
                             f"spec {old.get('spec')}; this command asks for {preset_name!r} and "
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
