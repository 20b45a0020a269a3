"""Stage-2 training of the world model (Eq. 20) with a frozen tokenizer.

One optimiser step:

    batch  = B windows of T frames drawn uniformly (with replacement)
    inp, tgt = teacher_forcing(batch)                          frames 0..T-2 in, 1..T-1 out
    out    = model.forward(inp)                                 all T-1 frames at once
    L      = world_loss_forward(out, tgt)                       Eq. 20, ``loss.py``
    grads  = model.backward(world_loss_backward(1, .))          by hand, reverse order
    AdamW step (decay on weight matrices only), cosine learning rate with warm-up

The loop itself (progress bar, periodic atomic checkpoints, exact resume including
the random state, Ctrl-C) is the shared ``rwref.nn.training.TrainLoop``. Stage 1
(Eq. 19, the tokenizer) is trained by ``rwref train vae``; here its codebooks are
frozen inputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rwref.nn.optim import AdamW, CosineSchedule, decays_weight
from rwref.nn.training import TrainLoop

from .loss import teacher_forcing, world_loss_backward, world_loss_forward

__all__ = ["TrainingWindows", "loss_and_grads", "make_optimizer", "train_world",
           "teacher_forced_accuracy"]


@dataclass
class TrainingWindows:
    """N windows of T frames: the arrays one training step samples from."""
    indices: np.ndarray          # (N, T, G, h, w) int
    prev_disp: np.ndarray        # (N, T, 2) displacement into each frame, metres
    valid: np.ndarray            # (N, T) bool: prev_disp[t] exists (False at a scene start)

    def __post_init__(self):
        if self.indices.ndim != 5 or self.indices.dtype.kind not in "iu":
            raise ValueError(f"TrainingWindows.indices: expected (N, T, G, h, w) integers, got "
                             f"{self.indices.dtype} {self.indices.shape}")
        N, T = self.indices.shape[:2]
        if self.prev_disp.shape != (N, T, 2) or self.valid.shape != (N, T):
            raise ValueError(f"TrainingWindows: prev_disp {self.prev_disp.shape} / valid "
                             f"{self.valid.shape} do not match indices (N={N}, T={T})")
        if N < 1 or T < 2:
            raise ValueError(f"TrainingWindows: need >= 1 window of >= 2 frames, got N={N}, T={T}")

    def __len__(self) -> int:
        return self.indices.shape[0]

    def batch(self, which) -> dict:
        which = np.asarray(which)
        return {"indices": self.indices[which].astype(np.int64),
                "prev_disp": self.prev_disp[which], "valid": self.valid[which]}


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
    warmup = min(max(1, steps // 20), steps - 1)
    schedule = CosineSchedule(lr, steps, warmup_steps=warmup, warmup_start_lr=lr * 0.1,
                              min_lr=lr * 0.05)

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
