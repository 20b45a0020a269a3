"""Token indices back to occupancy: the scene decoder d of paper §III-C.

    y^{t+1} = d(z^{t+1})          forecast tokens -> forecast 3D occupancy

The decoder is the frozen tokenizer's (stage 1). Anything with the method

    decode_indices(indices (B, G, h, w) int) -> (B, X, Y, Z) uint8 class grid

serves: ``rwref.amvae.model.SceneTokenizer`` does (Eq. 10 and the air-mask merge of
Eq. 13), and so does the stub ``rwref.world.synthetic.LookupDecoder``.
:func:`load_decoder` rebuilds the tokenizer from its checkpoint, by default the one
named in the token folder's ``index.json``.
"""

from __future__ import annotations

import os

import numpy as np

from .tokens_io import TokenSet, check_same_tokenizer

__all__ = ["load_decoder", "decode_frames"]


def load_decoder(tokens: TokenSet, checkpoint: str | None = None):
    """The tokenizer that made ``tokens`` (from ``checkpoint`` or index.json), checked to match."""
    from ..amvae.run_files import load_tokenizer
    path = checkpoint or tokens.checkpoint
    if path is None:
        raise ValueError(f"token folder {tokens.root} does not name its tokenizer checkpoint "
                         "(no index.json 'checkpoint'); pass --vae VAE_RUN/checkpoint.npz")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"tokenizer checkpoint {path} (named by {tokens.root}) does not "
                                "exist; pass --vae VAE_RUN/checkpoint.npz")
    model, meta = load_tokenizer(path)
    cb = model.group_codebooks().astype(np.float32)
    fp = dict(tokens.fingerprint())
    mine = {"variant": model.variant.name, "codebook_shape": list(cb.shape),
            "latent_hw": list(model.cfg.latent_hw), "codebook_hash": fp["codebook_hash"]
            if np.array_equal(cb, tokens.codebooks.astype(np.float32)) else "different codebooks"}
    check_same_tokenizer(mine, fp, f"the tokenizer {path}", f"token folder {tokens.root}")
    return model


def decode_frames(decoder, indices: np.ndarray, batch: int = 4) -> np.ndarray:
    """(N, G, h, w) -> (N, X, Y, Z) uint8, ``batch`` frames per decoder call."""
    if not hasattr(decoder, "decode_indices"):
        raise TypeError(f"decoder: {type(decoder).__name__} has no decode_indices(indices) method")
    out = [np.asarray(decoder.decode_indices(np.asarray(indices[i:i + batch], dtype=np.int64)))
           for i in range(0, len(indices), batch)]
    return np.concatenate(out).astype(np.uint8, copy=False)
