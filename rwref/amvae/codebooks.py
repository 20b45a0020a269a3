"""Codebook bookkeeping: usage statistics per codebook and a data-dependent initialisation.

* ``codebook_stats(model, indices)``: for every codebook of a variant, the perplexity
  exp(H(usage)) (K for uniform use, 1 when collapsed) and the number of dead codes of
  the indices that point into it (``quantizer.codebook_usage``).
* ``init_codebooks_from_latents(model, occ, rng)``: codes := random encoder latents.
"""

from __future__ import annotations

import numpy as np

from .grouped_vq import split_groups
from .model import SceneTokenizer
from .quantizer import codebook_usage

__all__ = ["codebook_stats", "init_codebooks_from_latents"]


def codebook_stats(model: SceneTokenizer, indices: np.ndarray) -> dict:
    """Per codebook: perplexity and dead codes of ``indices`` (B, G, h, w)."""
    out = {}
    K = model.cfg.codebook_size
    for name in model.codebook_names:
        groups = [g for g, n in enumerate(model.assignment) if n == name]
        u = codebook_usage(indices[:, groups], K)
        out[name] = {"perplexity": u.perplexity, "dead": u.dead, "K": K}
    return out


def init_codebooks_from_latents(model: SceneTokenizer, occ: np.ndarray,
                                rng: np.random.Generator, noise: float = 0.01) -> None:
    """Data-dependent codebook initialisation, in place: every code becomes a random
    encoder latent of ``occ`` (plus a little noise, so duplicates separate).

    Random codes at a scale unrelated to the latents leave most codes unreachable and
    the codebook collapses in the first steps; starting on the latents' own
    distribution keeps them all in play. (A resumed run then loads its checkpoint,
    which replaces these values.)
    """
    s = np.concatenate([model.encode(occ[i:i + 2])[0] for i in range(0, len(occ), 2)])
    v = split_groups(s, len(model.assignment))                  # (B, G, h, w, D)
    for name in model.codebook_names:
        groups = [g for g, n in enumerate(model.assignment) if n == name]
        pool = v[:, groups].reshape(-1, model.cfg.code_dim)
        K = model.cfg.codebook_size
        pick = rng.choice(len(pool), size=K, replace=len(pool) < K)
        cb = pool[pick] + noise * pool.std() * rng.standard_normal((len(pick), pool.shape[1]))
        model.params[name][...] = cb
