"""One loader for the checkpoints of the three stages (Img2Occ, tokenizer, world model).

A stage's checkpoint is an ``rwref.core.checkpoint`` file whose meta names the stage in
``meta["model"]`` and stores the model's spec under one key (``rwref.core.spec``).
Loading one, every stage the same way:

    1. the file exists                 else FileNotFoundError naming it and the command
                                       that makes one
    2. meta["model"] is the stage's    else ValueError "checkpoint P is not an Img2Occ
       tag                             checkpoint (model='vae'); make one with `...`"
    3. the stage's own checks of the   (``check_meta``: the tokenizer's variant, the world
       meta                            model's tokenizer fingerprint)
    4. the spec key is there and       else ValueError "checkpoint P: <spec>: lacks key 'x'"
       ``Spec.from_meta`` accepts it   (or the unknown key, or the mistyped value)
    5. the model built from the spec   else ValueError listing every missing, unexpected
       has the file's parameter names,  or mismatched parameter (``load_checkpoint``)
       shapes and dtypes
    6. the parameters are copied into ``model.params`` in place; returns (model, meta)

The file is opened with ``allow_pickle=False`` (``load_checkpoint``): a checkpoint is
numeric arrays and a JSON meta, never Python objects.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Callable

from .checkpoint import load_checkpoint

__all__ = ["StageCheckpoint", "read_stage_meta", "load_stage_model"]


@dataclass(frozen=True)
class StageCheckpoint:
    """What tells one stage's checkpoints apart, and what to say about a wrong one."""
    tag: str            # meta["model"], e.g. "img2occ"
    title: str          # for "is not <title> checkpoint", e.g. "an Img2Occ"
    spec_key: str       # the meta key of the spec, e.g. "spec"
    spec_cls: type      # the spec class (from_meta)
    command: str        # the command that makes one, e.g. "rwref train img2occ"


def read_stage_meta(path, kind: StageCheckpoint) -> dict:
    """The meta of ``path``, checked to be a ``kind`` checkpoint (steps 1-2 above)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"checkpoint {path}: no such file; make one with "
                                f"`{kind.command}`")
    _, _, meta = load_checkpoint(path)
    if not isinstance(meta, dict) or meta.get("model") != kind.tag:
        got = meta.get("model") if isinstance(meta, dict) else meta
        raise ValueError(f"checkpoint {path} is not {kind.title} checkpoint (model={got!r}); "
                         f"make one with `{kind.command}`")
    return meta


def load_stage_model(path, kind: StageCheckpoint, build: Callable,
                     check_meta: Callable | None = None):
    """Rebuild the model of a ``kind`` checkpoint. Returns (model, meta).

    ``build(spec, meta)`` makes a model with freshly initialised parameters of the right
    shapes; ``check_meta(meta)`` (optional) raises for a checkpoint this caller cannot use.
    """
    path = os.fspath(path)
    meta = read_stage_meta(path, kind)
    if check_meta is not None:
        check_meta(meta)
    if kind.spec_key not in meta:
        raise ValueError(f"checkpoint {path}: the meta lacks key {kind.spec_key!r} (the "
                         f"model's spec); make a new one with `{kind.command}`")
    try:
        spec = kind.spec_cls.from_meta(meta[kind.spec_key])
    except ValueError as exc:
        raise ValueError(f"checkpoint {path}: {exc}") from None
    model = build(spec, meta)
    params, _, _ = load_checkpoint(path, dict(model.params))
    for name, value in params.items():
        model.params[name][...] = value
    return model, meta
