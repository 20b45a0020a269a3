"""AdamW, a cosine learning-rate schedule with linear warm-up, and gradient clipping.

AdamW (Loshchilov & Hutter 2019; the update of PyTorch's ``torch.optim.AdamW``),
for every parameter w with gradient g, at step t = 1, 2, ...:

    w   <- w - lr * wd * w                         decoupled weight decay (uses w before the step)
    m   <- beta1 m + (1 - beta1) g
    v   <- beta2 v + (1 - beta2) g^2
    m^  = m / (1 - beta1^t),   v^ = v / (1 - beta2^t)      bias correction (m, v start at 0)
    w   <- w - lr * m^ / (sqrt(v^) + eps)

"Decoupled" means the decay is not added to g, so it is not rescaled by
1/sqrt(v^): a parameter with a zero gradient still shrinks by the factor
(1 - lr wd) each step. (Adam with an L2 term would instead move it by ~lr.)

Parameters are updated **in place** (``w -= ...`` on the stored arrays), so a
module's params dict and all its views see the new values. The state (m, v per
parameter, the step count t) is plain arrays; ``state_dict()`` flattens it to
``{"adamw.step": t, "adamw.m.<param>": m, "adamw.v.<param>": v}`` for
``rwref.core.checkpoint``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, MutableMapping

import numpy as np

from ..core.checks import check_finite

__all__ = ["AdamW", "CosineSchedule", "clip_grad_norm", "decays_weight"]


def decays_weight(name: str) -> bool:
    """The one weight-decay rule of every stage: decay the weight matrices and kernels of
    linear, convolution and attention layers (a parameter whose last name part is W, or
    Wq / Wk / Wv / Wo), not biases, norms, embeddings, codebooks or time embeddings."""
    return name.rsplit(".", 1)[-1].startswith("W")


def _check_same_keys(what: str, got, want) -> None:
    missing = sorted(set(want) - set(got))
    extra = sorted(set(got) - set(want))
    if missing or extra:
        raise ValueError(f"{what}: missing keys {missing}, unexpected keys {extra}")


class AdamW:
    """AdamW over a dict of arrays. ``step(grads)`` needs grads with exactly the params' keys.

    ``decay(name) -> bool`` chooses which parameters get weight decay (default: all;
    a common choice excludes biases and normalisation gains).
    """

    def __init__(self, params: MutableMapping, lr: float = 1e-3, betas: tuple = (0.9, 0.999),
                 eps: float = 1e-8, weight_decay: float = 0.01,
                 decay: Callable[[str], bool] | None = None):
        if not lr >= 0:
            raise ValueError(f"AdamW: lr must be >= 0, got {lr}")
        if not (0 <= betas[0] < 1 and 0 <= betas[1] < 1):
            raise ValueError(f"AdamW: betas must be in [0, 1), got {betas}")
        if not eps > 0:
            raise ValueError(f"AdamW: eps must be > 0, got {eps}")
        if not weight_decay >= 0:
            raise ValueError(f"AdamW: weight_decay must be >= 0, got {weight_decay}")
        for name, w in params.items():
            if not isinstance(w, np.ndarray) or w.dtype.kind != "f":
                raise TypeError(f"AdamW: parameter '{name}' must be a float numpy array, got "
                                f"{getattr(w, 'dtype', type(w).__name__)}")
        self.params = params
        self.lr, self.betas, self.eps, self.weight_decay = lr, tuple(betas), eps, weight_decay
        self.decay = decay or (lambda name: True)
        self.m = {k: np.zeros_like(w) for k, w in params.items()}
        self.v = {k: np.zeros_like(w) for k, w in params.items()}
        self.t = np.zeros((), np.int64)             # steps taken so far

    def step(self, grads: dict, lr: float | None = None) -> None:
        """One AdamW update of every parameter, in place. ``lr`` overrides ``self.lr``."""
        lr = self.lr if lr is None else lr
        _check_same_keys("AdamW.step grads", grads, self.params)
        for name, g in grads.items():
            w = self.params[name]
            if np.shape(g) != w.shape:
                raise ValueError(f"AdamW.step: grad '{name}' has shape {np.shape(g)}, "
                                 f"parameter has {w.shape}")
            check_finite(f"AdamW.step grad '{name}'", g)
        self.t += 1
        b1, b2 = self.betas
        t = int(self.t)
        bc1, bc2 = 1.0 - b1 ** t, 1.0 - b2 ** t
        for name, g in grads.items():
            w, m, v = self.params[name], self.m[name], self.v[name]
            if self.weight_decay and self.decay(name):
                w *= 1.0 - lr * self.weight_decay
            m *= b1
            m += (1.0 - b1) * g
            v *= b2
            v += (1.0 - b2) * np.square(g)
            w -= lr * (m / bc1) / (np.sqrt(v / bc2) + self.eps)

    def state_dict(self) -> dict:
        """Flat dict of arrays (copies): adamw.step, adamw.m.<name>, adamw.v.<name>."""
        state = {"adamw.step": self.t.copy()}
        for k in self.params:
            state[f"adamw.m.{k}"] = self.m[k].copy()
            state[f"adamw.v.{k}"] = self.v[k].copy()
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore from :meth:`state_dict`; keys, shapes and dtypes must match the params."""
        want = ["adamw.step"] + [f"adamw.{s}.{k}" for k in self.params for s in ("m", "v")]
        _check_same_keys("AdamW.load_state_dict", state, want)
        step = np.asarray(state["adamw.step"])
        if step.shape != () or step.dtype.kind not in "iu" or step < 0:
            raise ValueError(f"AdamW.load_state_dict: adamw.step must be a 0-d int >= 0, got "
                             f"{step!r} ({step.dtype}, shape {step.shape})")
        for k, w in self.params.items():
            for s in ("m", "v"):
                a = np.asarray(state[f"adamw.{s}.{k}"])
                if a.shape != w.shape or a.dtype != w.dtype:
                    raise ValueError(f"AdamW.load_state_dict: adamw.{s}.{k} has shape {a.shape} "
                                     f"dtype {a.dtype}, parameter has shape {w.shape} dtype {w.dtype}")
        self.t = step.astype(np.int64).copy()
        for k in self.params:
            self.m[k] = np.array(state[f"adamw.m.{k}"], copy=True)
            self.v[k] = np.array(state[f"adamw.v.{k}"], copy=True)


class CosineSchedule:
    """Linear warm-up from ``warmup_start_lr`` to ``peak_lr`` over ``warmup_steps``,
    then a half cosine down to ``min_lr`` at ``total_steps`` (and ``min_lr`` after):

        step < warmup:          lr = start + (peak - start) * step / warmup
        warmup <= step < total: lr = min + (peak - min) * (1 + cos(pi * q)) / 2,
                                q = (step - warmup) / (total - warmup)
        step >= total:          lr = min

    lr_at(0) = warmup_start_lr (peak_lr when warmup_steps = 0), lr_at(warmup) = peak_lr,
    lr_at(total) = min_lr. The schedule is continuous; its slope jumps at step = warmup.
    """

    def __init__(self, peak_lr: float, total_steps: int, warmup_steps: int = 0,
                 warmup_start_lr: float = 0.0, min_lr: float = 0.0):
        if not 0 <= warmup_steps < total_steps:
            raise ValueError(f"CosineSchedule: need 0 <= warmup_steps < total_steps, got "
                             f"warmup_steps={warmup_steps}, total_steps={total_steps}")
        if min(peak_lr, warmup_start_lr, min_lr) < 0:
            raise ValueError("CosineSchedule: learning rates must be >= 0")
        self.peak_lr, self.total_steps, self.warmup_steps = peak_lr, total_steps, warmup_steps
        self.warmup_start_lr, self.min_lr = warmup_start_lr, min_lr

    def lr_at(self, step: int) -> float:
        if step < 0:
            raise ValueError(f"CosineSchedule.lr_at: step must be >= 0, got {step}")
        if step < self.warmup_steps:
            return self.warmup_start_lr + (self.peak_lr - self.warmup_start_lr) * step / self.warmup_steps
        if step >= self.total_steps:
            return self.min_lr
        q = (step - self.warmup_steps) / (self.total_steps - self.warmup_steps)
        return self.min_lr + (self.peak_lr - self.min_lr) * 0.5 * (1.0 + math.cos(math.pi * q))


def clip_grad_norm(grads: dict, max_norm: float) -> float:
    """Scale all grads in place so their global L2 norm is at most ``max_norm``.

    total = sqrt(sum over every entry of every grad of g^2) (accumulated in float64).
    If total > max_norm every grad is multiplied by max_norm / (total + 1e-6)
    (PyTorch's ``clip_grad_norm_``; the 1e-6 guards total -> 0). Returns total,
    the norm *before* clipping. A non-finite gradient raises ``ValueError`` naming it
    (scaling NaNs would silently poison the step).
    """
    if not max_norm > 0:
        raise ValueError(f"clip_grad_norm: max_norm must be > 0, got {max_norm}")
    sq = 0.0
    for name, g in grads.items():
        check_finite(f"clip_grad_norm grad '{name}'", g)
        sq += float(np.sum(np.square(g, dtype=np.float64)))
    total = math.sqrt(sq)
    if total > max_norm:
        scale = max_norm / (total + 1e-6)
        for g in grads.values():
            g *= scale
    return total
