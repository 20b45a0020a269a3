"""Reference cases of the scene tokenizer's own ops, float64: "vq_quantizer" (Eq. 9, 15-16)
and "air_mask_split_merge" (Eq. 11-13).

``vq_quantizer``: :func:`rwref.amvae.grouped_vq.grouped_vq_forward/backward` on a latent
s (B=1, G D = 8, h=3, w=3) of G = 2 groups of D = 4 channels (channel g D + d belongs to
group g), group 0 quantised in param.codebook_air (K=5, D=4), group 1 in
param.codebook_nair (5, 4), beta = 0.25. With v_g the M = B h w vectors of group g:

    k*(n) = argmin_k ||v_n - C_g[k]||^2      (ties to the lower index; the case keeps the
                                              nearest and second-nearest >= 0.05 apart)
    q_n   = C_g[k*(n)]                        output.q, back in the (B, G D, h, w) layout
    L     = sum_g [ mean (sg[v] - q)^2 + beta mean (v - sg[q])^2 ]    means over M D entries
    ds    = dq (straight-through: the decoder's gradient copied) + beta 2 (v - q) / (M D)
    dC_g[k] = sum_{n: k*(n) = k} 2 (q_n - v_n) / (M D)   (the codebook term only; an unused
                                                          code gets 0)
for cotangent.q (random) and cotangent.loss = 1. Pitfalls: beta on the codebook term
instead of the commitment term (scales dC by beta and ds's commitment part by 1/beta); a
sum over D and mean over M (all loss terms and gradients x D); a mean over the groups (x
1/2); no straight-through (ds = commitment part only, or 0); gradient from q to the
codebook (dC picks up the decoder's dq); reading channels as d G + g (wrong groups).
Intermediates: v (B, G, h, w, D), dist2 (B, G, h, w, K) = ||v - C_g[k]||^2, indices
(B, G, h, w) as float64, q grouped (B, G, h, w, D), per-group loss_codebook (G,) and
loss_commitment (G,), both without beta (equal in value; beta enters output.loss only). The stored gradient is the straight-through estimator, not the
derivative of the forward (argmin is piecewise constant); a finite difference checks it
on the surrogate q = v + sg[q0 - v0] (``grouped_vq.FrozenVQ``), whose exact derivative it is.
Float32 (measured, the same op on float32 casts; rwref sums the loss terms in float64):
max relative error over the entries above 1 % of the largest / max absolute error over
the largest entry: outputs 4e-8 / 2.4e-8, intermediates 1.9e-7 / 1e-7, gradients 3e-7 /
8e-8; tolerance (2e-6, 2e-7) for every key. An independent float32 torch port
(tests/reference/test_torch_ports.py) uses up to 0.22 of it, on output.q: the idiom
v + (q - v).detach() leaves q off by about ulp(|v|); q + (v - v.detach()) is exact.

``air_mask_split_merge``: one class grid o (B=1, X=4, Y=3, Z=2), values 0..17 with 17 =
air (free), and two heads' logits in the model's layout, class axis last: air_logits
(B, X, Y, Z, 2) (channel 1 = "air") and nair_logits (B, X, Y, Z, 18).

    Eq. 11  I_M(o) = [o != 17]                          intermediate.indicator
    Eq. 12  o'_Air = 1 - I_M(o),  o'_N-Air = o where I_M(o) else 17 (= o itself)
    Eq. 13  mask = argmax(air_logits) == 1;  o^ = 17 where mask, else argmax over classes
            0..16 of nair_logits                        output.merged
The default reading (DESIGN.md §5, nair_target="non_air"): the non-air head is scored on
the non-air voxels (I_M(o) = 1) only, so its air logit is never trained and the merge takes
its argmax over 0..16; output.merged_nair_all is the ablation's merge (nair_target="all",
argmax over all 18), which differs at the voxels where the non-air head's class-17 logit
is its largest but the air head says "not air" (the case has some). Pitfalls: channel 0 as
"air" (the mask inverts), o'_Air = I_M(o) (inverted), argmax over 18 in the default
reading (17 leaks in where the air head said not-air). The merge is an argmax of integer
grids: not differentiable, so the case has no gradients (each head's loss acts on its own
logits; see amvae_smoke). Every argmax keeps its best logit >= 0.1 above the second.
Integer grids are stored as float64. Float32: exact (tolerance 0) on every output.
"""

from __future__ import annotations

import numpy as np

from ..amvae.air_mask import merge_air, non_air_indicator, split_air
from ..amvae.grouped_vq import FrozenVQ, grouped_vq_backward, grouped_vq_forward, split_groups
from ..data.classes import FREE

from .registry import case_arrays, case_group, register

__all__ = ["argmin_margin", "argmax_margin", "RERUN", "FORWARD"]

VQ_SHAPE = dict(B=1, G=2, h=3, w=3, D=4, K=5)
BOOKS = ("codebook_air", "codebook_nair")          # group 0, group 1 (the AM-VAE's names)
GRID = (1, 4, 3, 2)


def argmin_margin(v: np.ndarray, books: list) -> float:
    """Smallest gap between the nearest and second-nearest squared distance.
    v (B, G, h, w, D), books[g] (K, D)."""
    gaps = []
    for g, cb in enumerate(books):
        d2 = np.sort(((v[:, g, ..., None, :] - cb) ** 2).sum(-1).reshape(-1, cb.shape[0]), axis=1)
        gaps.append(float((d2[:, 1] - d2[:, 0]).min()))
    return min(gaps)


def argmax_margin(logits: np.ndarray) -> float:
    """Smallest gap between the largest and second-largest logit along the last axis."""
    top = np.sort(logits, axis=-1)
    return float((top[..., -1] - top[..., -2]).min())



def _vq(a: dict, dtype, frozen: FrozenVQ | None = None):
    books = {name: np.asarray(a[f"param.{name}"], dtype) for name in BOOKS}
    s = np.asarray(a["input.s"], dtype)
    return grouped_vq_forward(s, books, BOOKS, float(a["input.beta"]), frozen)


def _vq_case(a: dict, dtype=np.float64) -> dict:
    (q, indices, loss), cache = _vq(a, dtype)
    g = grouped_vq_backward(np.asarray(a["cotangent.q"], dtype), float(a["cotangent.loss"]), cache)
    dist2 = np.stack([((cache.v[:, i, ..., None, :] - np.asarray(a[f"param.{n}"], dtype)) ** 2)
                      .sum(-1) for i, n in enumerate(BOOKS)], axis=1)
    return case_arrays(
        inputs=case_group(a, "input"), params=case_group(a, "param"), cotangents=case_group(a, "cotangent"),
        intermediates=[("v", cache.v), ("dist2", dist2),
                       ("indices", cache.indices.astype(np.float64)), ("q_grouped", cache.q),
                       ("loss_codebook", cache.terms[:, 0]),
                       ("loss_commitment", cache.terms[:, 1])],
        outputs={"q": q, "indices": indices.astype(np.float64), "loss": np.array(loss)},
        grad_inputs={"s": g.ds}, grad_params={n: g.dcodebooks[n] for n in BOOKS})


@register("vq_quantizer", eqs=[9, 15, 16], seed=901,
          float32={"*": (2e-6, 2e-7)})
def vq_quantizer_case(rng):
    """Grouped nearest-code VQ (G=2 groups of D=4, K=5 codes per codebook, h=w=3), the
    codebook + beta commitment loss, straight-through gradients."""
    B, G, h, w, D, K = (VQ_SHAPE[k] for k in "B G h w D K".split())
    for _ in range(200):
        books = {n: rng.standard_normal((K, D)) for n in BOOKS}
        s = rng.standard_normal((B, G * D, h, w))
        if argmin_margin(split_groups(s, G), [books[n] for n in BOOKS]) >= 0.05:
            break
    else:
        raise RuntimeError("vq_quantizer: no latent with an argmin margin found")
    a = {"input.s": s, "input.beta": np.array(0.25), "cotangent.q": rng.standard_normal(s.shape),
         "cotangent.loss": np.array(1.0)}
    a.update({f"param.{n}": books[n] for n in BOOKS})
    return _vq_case(a)


def _vq_forward(a: dict) -> dict:
    """The straight-through surrogate at the stored base point (see the module docstring)."""
    frozen = FrozenVQ(np.asarray(a["intermediate.03.indices"]).astype(np.int64),
                      a["intermediate.01.v"], a["intermediate.04.q_grouped"])
    (q, _, loss), _ = _vq(a, np.float64, frozen)
    return {"q": q, "loss": np.array(loss)}


def _air_case(a: dict, dtype=np.float64) -> dict:
    occ = np.asarray(a["input.occ"]).astype(np.uint8)
    air, nair = np.asarray(a["input.air_logits"], dtype), np.asarray(a["input.nair_logits"], dtype)
    o_air, o_nair = split_air(occ)
    air_pred = np.argmax(air, axis=-1)
    nair_pred = np.argmax(nair[..., :FREE], axis=-1)     # classes 0..16 (FREE is the last)
    f64 = lambda x: np.asarray(x, np.float64)            # noqa: E731
    return case_arrays(
        inputs=case_group(a, "input"),
        intermediates=[("indicator", f64(non_air_indicator(occ))), ("o_air", f64(o_air)),
                       ("o_nair", f64(o_nair)), ("air_mask", f64(air_pred == 1)),
                       ("nair_argmax", f64(nair_pred))],
        outputs={"merged": f64(merge_air(air, nair, class_axis=-1, non_air_only=True)),
                 "merged_nair_all": f64(merge_air(air, nair, class_axis=-1))})


@register("air_mask_split_merge", eqs=[11, 12, 13], seed=902,
          float32={"*": (1e-4, 1e-6), "output.*": (0.0, 0.0), "intermediate.*": (0.0, 0.0)})
def air_mask_split_merge_case(rng):
    """Eq. 11-13 on a 4x3x2 class grid: the air / non-air split of the input and the merge
    of the two heads' argmax (default reading: non-air argmax over classes 0..16)."""
    for _ in range(200):
        occ = np.where(rng.random(GRID) < 0.5, FREE, rng.integers(0, FREE, GRID))
        air = rng.standard_normal(GRID + (2,)) * 2.0
        nair = rng.standard_normal(GRID + (18,)) * 2.0
        # where the air head says "not air", let the non-air head's air logit win at a few
        # voxels, so that the two readings of the merge differ there
        not_air = np.argmax(air, -1) == 0
        flip = not_air & (rng.random(GRID) < 0.4)
        nair[..., FREE] = np.where(flip, nair.max(-1) + 1.0, nair[..., FREE])
        margins = (argmax_margin(air), argmax_margin(nair), argmax_margin(nair[..., :FREE]))
        merged = merge_air(air, nair, class_axis=-1, non_air_only=True)
        merged_all = merge_air(air, nair, class_axis=-1)
        if (min(margins) >= 0.1 and (merged != merged_all).sum() >= 2 and (occ != FREE).any()
                and (occ == FREE).any() and not_air.any() and (~not_air).any()):
            break
    else:
        raise RuntimeError("air_mask_split_merge: no grid with argmax margins found")
    return _air_case({"input.occ": occ.astype(np.float64), "input.air_logits": air,
                      "input.nair_logits": nair})


# RERUN[case](arrays, dtype): the case recomputed from its stored inputs in dtype;
# FORWARD[case](arrays): the outputs paired with the cotangents, for finite differences.
RERUN = {"vq_quantizer": _vq_case, "air_mask_split_merge": _air_case}
FORWARD = {"vq_quantizer": _vq_forward}
