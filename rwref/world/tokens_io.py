"""Reading the frozen tokenizer's token export for the world model.

``rwref tokens export --checkpoint CKPT --data DIR --out TOKENS`` (``rwref.amvae.tokens``)
writes one ``<scene>.npz`` per scene (``indices`` (T, G, h, w), ``sample_tokens``,
``codebooks`` (G, K, D), ``variant``) and ``index.json`` (variant, tokenizer checkpoint,
shapes, scenes). :class:`TokenSet` loads a whole folder, checks that every file comes
from one tokenizer, and looks frames up by nuScenes sample token.

A world model is tied to its tokenizer: its input embedding has G D inputs and its
heads G K outputs, and the code indices mean nothing under other codebooks. The
:meth:`TokenSet.fingerprint` (variant, codebook shape, a hash of the codebooks) goes
into the world model's checkpoint, and :func:`check_same_tokenizer` refuses a mismatch
with a message that says what to run.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
from dataclasses import dataclass, field

import numpy as np

__all__ = ["TokenSet", "check_same_tokenizer", "EXPORT_HINT"]

EXPORT_HINT = "rwref tokens export --checkpoint VAE_RUN/checkpoint.npz --data DATA_DIR --out TOKENS_DIR"


def _codebook_hash(codebooks: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(codebooks, dtype=np.float32).tobytes()).hexdigest()[:16]


@dataclass
class TokenSet:
    root: str
    variant: str
    codebooks: np.ndarray                # (G, K, D)
    scenes: dict                         # scene name -> (T, G, h, w) int16 indices
    scene_tokens: dict                   # scene name -> list of T sample tokens
    checkpoint: str | None = None        # the tokenizer checkpoint (from index.json)
    preset: str | None = None            # the preset the tokenizer was trained at
    where: dict = field(default_factory=dict)   # sample token -> (scene, frame)

    @classmethod
    def load(cls, root) -> "TokenSet":
        from ..amvae.tokens import INDEX_NAME, load_tokens
        root = os.fspath(root)
        if not os.path.isdir(root):
            raise FileNotFoundError(f"token folder {root}: no such folder; make it with "
                                    f"`{EXPORT_HINT}`")
        index = {}
        index_path = os.path.join(root, INDEX_NAME)
        if os.path.isfile(index_path):
            with open(index_path) as f:
                index = json.load(f)
        files = sorted(glob.glob(os.path.join(root, "*.npz")))
        if not files:
            raise FileNotFoundError(f"token folder {root}: no <scene>.npz token files; make them "
                                    f"with `{EXPORT_HINT}`")
        variant = codebooks = None
        scenes, scene_tokens, where = {}, {}, {}
        for path in files:
            tok = load_tokens(path)
            if variant is None:
                variant, codebooks, first = tok["variant"], tok["codebooks"], path
            elif tok["variant"] != variant or tok["codebooks"].shape != codebooks.shape or \
                    not np.array_equal(tok["codebooks"], codebooks):
                raise ValueError(f"token folder {root} mixes tokenizers: {os.path.basename(path)} "
                                 f"has variant {tok['variant']!r} codebooks {tok['codebooks'].shape}, "
                                 f"{os.path.basename(first)} has {variant!r} {codebooks.shape}; "
                                 f"re-export into an empty folder with `{EXPORT_HINT}`")
            idx = tok["indices"]
            if idx.dtype.kind not in "iu" or (idx.size and (idx.min() < 0 or idx.max() >= codebooks.shape[1])):
                raise ValueError(f"token file {path}: indices must be integers in [0, "
                                 f"K={codebooks.shape[1]}), got {idx.dtype} {idx.min()}..{idx.max()}")
            scene = tok.get("scene") or os.path.splitext(os.path.basename(path))[0]
            scenes[scene] = idx
            scene_tokens[scene] = [str(s) for s in tok["sample_tokens"]]
            for t, s in enumerate(scene_tokens[scene]):
                where[s] = (scene, t)
        hw = {v.shape[2:] for v in scenes.values()}
        if len(hw) != 1:
            raise ValueError(f"token folder {root}: scenes have different latent grids {sorted(hw)}")
        return cls(root, variant, np.asarray(codebooks), scenes, scene_tokens,
                   index.get("checkpoint"), index.get("preset") or tok.get("preset") or None, where)

    @property
    def latent_hw(self) -> tuple:
        return tuple(next(iter(self.scenes.values())).shape[2:])

    def check_preset(self, preset_name: str) -> None:
        """Tokens of a tokenizer trained at another preset decode to another grid: refuse."""
        if self.preset and self.preset != preset_name:
            raise ValueError(f"token folder {self.root} comes from a tokenizer trained at preset "
                             f"{self.preset!r}, but preset {preset_name!r} was asked for; pass "
                             f"--preset {self.preset} or export tokens of a {preset_name!r} "
                             f"tokenizer (`{EXPORT_HINT}`)")

    def fingerprint(self) -> dict:
        G, K, D = self.codebooks.shape
        return {"variant": self.variant, "codebook_shape": [G, K, D],
                "latent_hw": list(self.latent_hw), "codebook_hash": _codebook_hash(self.codebooks)}

    def frames(self, sample_tokens) -> np.ndarray:
        """(T, G, h, w) indices of the given samples, in the given order."""
        missing = [s for s in sample_tokens if s not in self.where]
        if missing:
            raise ValueError(f"token folder {self.root} has no tokens for {len(missing)} of the "
                             f"requested samples (e.g. {missing[0]!r}); export tokens for this data "
                             f"set with `{EXPORT_HINT}`")
        return np.stack([self.scenes[sc][t] for sc, t in (self.where[s] for s in sample_tokens)])


def check_same_tokenizer(expected: dict, got: dict, what_expected: str, what_got: str) -> None:
    """Raise ValueError (saying what to run) unless two fingerprints describe one tokenizer."""
    problems = [f"{k}: {expected.get(k)!r} vs {got.get(k)!r}"
                for k in ("variant", "codebook_shape", "latent_hw", "codebook_hash")
                if expected.get(k) != got.get(k)]
    if problems:
        raise ValueError(f"{what_got} comes from another tokenizer than {what_expected} ("
                         + "; ".join(problems) + "). Export tokens with the tokenizer the world "
                         f"model was trained on (`{EXPORT_HINT}`), or train a world model on these "
                         "tokens (`rwref train world --tokens TOKENS_DIR --data DATA_DIR --out RUN_DIR`)")
