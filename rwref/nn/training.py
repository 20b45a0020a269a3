"""The one training loop every model uses: progress, checkpoints, exact resume.

    def step_fn(step, rng) -> (loss, grads, logs):   # one optimiser step's maths
        ...
    loop = TrainLoop(params, optimizer, schedule, ckpt_path, total_steps,
                     checkpoint_every=50, meta={"model": "vae", ...})
    history = loop.run(step_fn, rng)

Resume is *exact*: the checkpoint stores the parameters, the AdamW state, the
step counter, the loss history and the ``np.random.Generator`` state (as JSON in
the checkpoint's meta), so an interrupted run that is started again produces
the same losses as an uninterrupted one with the same seed. Ctrl-C saves a
checkpoint at a step boundary before exiting:

* the first Ctrl-C lets the current step finish and be applied, then saves and
  stops. Nothing is raised inside the step: a KeyboardInterrupt raised at an
  arbitrary bytecode can land in a finalizer (``__del__``, a weakref callback),
  where Python prints it and carries on, so the interrupt would be lost; and a
  ``step_fn`` that changes state in place (the tokenizer's dead-code restart)
  would be saved half done;
* a second Ctrl-C during the step's maths (``step_fn``, which may already have
  drawn from the generator for its batch) stops at once: the step is dropped, and
  the generator's state from *before* the step is saved, so the resumed run draws
  the same batch again;
* while a step is being applied (gradient clipping, the optimiser's in-place
  update, the step counter) every interrupt waits until the step is complete, so
  no half-updated parameters are ever saved.

A checkpoint is only written when every parameter is finite, so training never
replaces the last good checkpoint with a broken one.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..core.checkpoint import load_checkpoint, save_checkpoint
from .optim import AdamW, clip_grad_norm

__all__ = ["TrainLoop", "rng_state", "set_rng_state", "RUN_SETTINGS"]

# The settings that make a run what it is. Resuming a checkpoint with other values would
# be another run under the old one's name (and its provenance would no longer be true),
# so it is refused. They are compared where both the checkpoint's meta and this run's
# have them, at the top level or in an "options" dict.
RUN_SETTINGS = ("seed", "batch", "batch_size", "lr")


def _run_settings(meta: dict) -> dict:
    out = {k: meta[k] for k in RUN_SETTINGS if k in meta}
    options = meta.get("options")
    if isinstance(options, dict):
        out.update({k: options[k] for k in RUN_SETTINGS if options.get(k) is not None})
    return out


def rng_state(rng: np.random.Generator) -> dict:
    """A JSON-serialisable snapshot of a Generator (its bit generator's state)."""
    state = rng.bit_generator.state
    return _jsonable(state)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return {"__array__": obj.tolist(), "dtype": str(obj.dtype)}
    if isinstance(obj, (np.integer,)):
        return int(obj)
    return obj


def _unjson(obj):
    if isinstance(obj, dict):
        if "__array__" in obj:
            return np.array(obj["__array__"], dtype=obj["dtype"])
        return {k: _unjson(v) for k, v in obj.items()}
    return obj


def set_rng_state(rng: np.random.Generator, state: dict) -> None:
    rng.bit_generator.state = _unjson(state)


class _InterruptGuard:
    """Ctrl-C (SIGINT) at step boundaries: the first one is held back and raised as
    KeyboardInterrupt by :meth:`release` once the step is applied; a second one during
    the step's maths is raised at once, and none while ``committing`` (module docstring)."""

    def __init__(self):
        self.committing = False
        self.pending = False
        self._old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            old = signal.getsignal(signal.SIGINT)
            if old is not signal.SIG_IGN:     # a process started with Ctrl-C ignored keeps it so
                self._old = old
                signal.signal(signal.SIGINT, self._handler)
        return self

    def _handler(self, signum, frame):
        if self.pending and not self.committing:
            raise KeyboardInterrupt          # a second Ctrl-C: stop inside the step
        if not self.pending:
            sys.stderr.write("\nrwref: Ctrl-C: stopping after this step (again to stop now)\n")
        self.pending = True

    def release(self) -> None:
        self.committing = False
        if self.pending:
            self.pending = False
            raise KeyboardInterrupt

    def __exit__(self, exc_type, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        if self.pending and exc_type is None:
            self.pending = False             # a Ctrl-C after the last step's release
            raise KeyboardInterrupt
        return False


@dataclass
class TrainLoop:
    params: dict
    optimizer: AdamW
    lr_at: Callable[[int], float]
    checkpoint_path: str | None
    total_steps: int
    checkpoint_every: int = 50
    clip_norm: float | None = 1.0
    meta: dict = field(default_factory=dict)
    progress: bool = True
    history: list = field(default_factory=list)
    step: int = 0

    def save(self, rng: np.random.Generator) -> None:
        if self.checkpoint_path is None:
            return
        for name, value in self.params.items():
            if not np.isfinite(value).all():
                raise FloatingPointError(
                    f"parameter {name} is not finite at step {self.step}; the last good "
                    f"checkpoint {self.checkpoint_path} is kept")
        meta = dict(self.meta, step=self.step, history=self.history, rng=rng_state(rng))
        save_checkpoint(self.checkpoint_path, dict(self.params), self.optimizer.state_dict(), meta)

    def try_resume(self, rng: np.random.Generator) -> bool:
        """Load the checkpoint if one exists (and matches the model). True if resumed."""
        if self.checkpoint_path is None or not os.path.exists(self.checkpoint_path):
            return False
        # The identity (model, variant, preset) is checked before the parameter shapes:
        # a checkpoint of another variant must be named as such, not reported as a
        # puzzling shape mismatch of some parameter.
        _, _, meta = load_checkpoint(self.checkpoint_path)
        for key in ("model", "variant", "preset"):
            if key in self.meta and meta.get(key) != self.meta[key]:
                raise ValueError(f"checkpoint {self.checkpoint_path} was made for {key}="
                                 f"{meta.get(key)!r}, this run has {key}={self.meta[key]!r}")
        theirs, ours = _run_settings(meta), _run_settings(self.meta)
        changed = [k for k in ours if k in theirs and theirs[k] != ours[k]]
        if changed:
            said = ", ".join(f"{k}={theirs[k]!r} (this run: {ours[k]!r})" for k in changed)
            raise ValueError(f"checkpoint {self.checkpoint_path} was trained with {said}; "
                             f"resume with the same settings, or train into another folder")
        params, optim_state, meta = load_checkpoint(self.checkpoint_path, dict(self.params))
        for name, value in params.items():
            self.params[name][...] = value       # in place: module views stay valid
        self.optimizer.load_state_dict(optim_state)
        self.step = int(meta["step"])
        self.history = list(meta.get("history", []))
        set_rng_state(rng, meta["rng"])
        return True

    def run(self, step_fn: Callable, rng: np.random.Generator,
            stop_after: int | None = None) -> list:
        """Run until ``total_steps`` (or ``stop_after`` more steps, for tests)."""
        from tqdm import tqdm

        if self.try_resume(rng) and self.step > self.total_steps:
            raise ValueError(f"checkpoint {self.checkpoint_path} is at step {self.step}, beyond "
                             f"this run's {self.total_steps} steps: it belongs to a longer run "
                             f"(ask for at least {self.step} steps, or train into another folder)")
        end = self.total_steps if stop_after is None else min(self.total_steps,
                                                               self.step + stop_after)
        bar = tqdm(total=self.total_steps, initial=self.step, disable=not self.progress,
                   desc=self.meta.get("model", "train"), dynamic_ncols=True)
        guard = _InterruptGuard()
        before = None                      # the generator's state before an unfinished step
        try:
            with guard:
                while self.step < end:
                    before = rng.bit_generator.state
                    loss, grads, logs = step_fn(self.step, rng)
                    if not np.isfinite(loss):
                        raise FloatingPointError(f"loss is {loss} at step {self.step}")
                    guard.committing = True            # from here on the step is applied whole
                    if self.clip_norm is not None:
                        clip_grad_norm(grads, self.clip_norm)
                    self.optimizer.step(grads, lr=self.lr_at(self.step))
                    self.step += 1
                    self.history.append(float(loss))
                    before = None
                    guard.release()                    # a Ctrl-C held back is raised here
                    bar.update(1)
                    bar.set_postfix(loss=f"{loss:.4f}", **{k: f"{v:.3g}" for k, v in logs.items()})
                    if self.step % self.checkpoint_every == 0 or self.step == end:
                        self.save(rng)
        except KeyboardInterrupt:
            if before is not None:         # interrupted inside step_fn: draw its batch again
                rng.bit_generator.state = before
            self.save(rng)
            bar.close()
            raise
        bar.close()
        return self.history
