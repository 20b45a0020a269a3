"""Reference cases for the scene tokenizer (DESIGN.md §5, §8), all float64.

* ``amvae_smoke`` (Eq. 8-16): the AM-VAE at the smoke preset's widths (E = 4, trunk
  16/16, D = 8, K = 32, G = 2 groups: group 0 = air pass / C_Air, group 1 = non-air pass /
  C_N-Air), downsample 2, beta = 1, lambda1 = 1, on one 16 x 16 x 4 hand-made scene
  (``rwref.amvae.toy``).
* ``vqvae_smoke`` (Eq. 8-10, 14-16): the OccWorld VQ-VAE baseline at the same sizes
  (one pass, both groups in one codebook).

Layouts (see ``rwref/amvae/*.py`` docstrings):
  class embedding: x[b, z E + e, i, j] = T[o[b, i, j, z], e] (height folded into channels);
  latents s (B, G D, h, w) with channel g D + d; for the AM-VAE the air pass's groups come first;
  logits (B, X, Y, Z, V), tied: logits[..., c] = <decoder slice at height z, T[c]>;
  indices (B, G, h, w), ties in the argmin go to the lower index (the case keeps a margin).
Which voxels score the non-air head (DESIGN.md §5): ``amvae_smoke`` uses the default
reading of Eq. 14, ``nair_target="non_air"`` (the non-air head's CE and Lovász see the
non-air voxels only); ``amvae_smoke_nair_all`` the ablation ``"all"`` (every voxel, air
ones with the air class), which is what reference v1's ``amvae_smoke`` held.
Loss = sum over heads of CE + lambda1 Lovasz-softmax ("present" classes, over the voxels
  the head scores)
  + sum over groups of mean((sg[s] - q)^2) + beta mean((s - sg[q])^2).
Gradients: the straight-through estimator (the decoder's gradient copied onto s);
  codebooks get gradients from the codebook term only; each embedding table sums its
  input-side and output-side (tied head) gradients. ``cotangent.loss`` = 1.
Codebooks are initialised from the encoder's latents (as ``rwref train vae`` does).
``trajectory.loss`` holds the loss before each of 3 AdamW steps and after the last
(lr 1e-3, betas (0.9, 0.999), eps 1e-8, weight decay 0.01 on conv/linear weights
``*.W*`` only, no clipping, full batch = the one grid).
Integer arrays (occ, indices, the merged grid) are stored as float64 holding integers.
"""

from __future__ import annotations

import numpy as np

from ..amvae.codebooks import init_codebooks_from_latents
from ..amvae.model import SceneTokenizer
from ..amvae.tokenizer_config import TokenizerConfig
from ..amvae.toy import toy_scene
from ..config import get_preset
from ..nn.optim import AdamW, decays_weight

from .registry import case_arrays, register

GRID = (16, 16, 4)


def _config(nair_target: str = "non_air") -> TokenizerConfig:
    return TokenizerConfig.from_preset(get_preset("smoke"), grid=GRID, nair_target=nair_target)


def _argmin_margin(v: np.ndarray, books: list) -> float:
    """Smallest gap between the nearest and second-nearest squared distance."""
    gaps = []
    for g, cb in enumerate(books):
        d2 = ((v[:, g].reshape(-1, v.shape[-1])[:, None, :] - cb[None]) ** 2).sum(-1)
        part = np.sort(d2, axis=1)
        gaps.append(float((part[:, 1] - part[:, 0]).min()))
    return min(gaps)


def _case(rng: np.random.Generator, variant: str, nair_target: str = "non_air") -> dict:
    cfg = _config(nair_target)
    occ = toy_scene(rng, GRID)[None]
    model = SceneTokenizer(rng, cfg, variant, dtype=np.float64)
    init_codebooks_from_latents(model, occ, rng)
    params0 = {k: v.copy() for k, v in model.params.items()}

    loss, cache = model.forward(occ)
    _, grads = model.backward(1.0, cache)
    margin = _argmin_margin(cache.vq.v, [model.params[n] for n in model.assignment])
    if margin < 1e-6:
        raise AssertionError(f"reference case {variant}: argmin margin {margin} too small")

    inter = [("latents", cache.s), ("indices", cache.indices.astype(np.float64)),
             ("quantised", cache.q)]
    inter += [(f"logits_{p.name}", logits) for p, logits in zip(model.passes, cache.logits)]
    inter += [(f"loss_{k}", np.array(float(v))) for k, v in cache.terms.items()]
    reconstruction = model.predict_from_logits(cache.logits).astype(np.float64)

    opt = AdamW(model.params, lr=1e-3, weight_decay=0.01, decay=decays_weight)
    losses = []
    for _ in range(3):
        step_loss, step_cache = model.forward(occ)
        losses.append(step_loss)
        opt.step(model.backward(1.0, step_cache)[1])
    losses.append(model.forward(occ)[0])
    return case_arrays(
        inputs={"occ": occ.astype(np.float64)}, params=params0,
        cotangents={"loss": np.array(1.0)}, intermediates=inter,
        outputs={"loss": np.array(loss), "reconstruction": reconstruction},
        grad_params={k: np.asarray(v, np.float64) for k, v in grads.items()},
        trajectory={"loss": np.array(losses)})


@register("amvae_smoke", eqs=[8, 9, 10, 11, 12, 13, 14, 15, 16], seed=801,
          description="AM-VAE (air mask + separate codebooks), smoke widths, one 16x16x4 scene")
def amvae_smoke_case(rng: np.random.Generator) -> dict:
    return _case(rng, "amvae")


@register("amvae_smoke_nair_all", eqs=[8, 9, 10, 11, 12, 13, 14, 15, 16], seed=801,
          description="AM-VAE as amvae_smoke, with the non-air head scored on every voxel "
                      "(--nair-target all, the ablation)")
def amvae_smoke_nair_all_case(rng: np.random.Generator) -> dict:
    return _case(rng, "amvae", nair_target="all")


@register("vqvae_smoke", eqs=[8, 9, 10, 14, 15, 16], seed=802,
          description="OccWorld VQ-VAE baseline, smoke widths, one 16x16x4 scene")
def vqvae_smoke_case(rng: np.random.Generator) -> dict:
    return _case(rng, "vqvae")
