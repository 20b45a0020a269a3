"""Reference case of the tokenizer's 3D-convolution stem (``--encoder 3d``, Eq. 8 and 10), float64.

``stem3d``: the two places where the stem sits in the tokenizer (``rwref.amvae.stem3d``,
``rwref.amvae.model``), with the layouts around them. Sizes B = 1, (X, Y, Z) = (5, 4, 3),
E = 2 embedding channels, V = 18 classes; the sizes differ so that a swapped axis shows.

Encoder side (before the 2D encoder, Eq. 8), from the class grid input.occ (B, X, Y, Z):

    v[b, e, z, i, j] = T[o[b, i, j, z], e]               intermediate.01.enc_volume (B, E, Z, X, Y)
    h1 = conv1(v)                                         intermediate.02.enc_h1
    a1 = swish(GN(h1))                                    intermediate.03.enc_a1
    h2 = conv2(a1)                                        intermediate.04.enc_h2 (1 x 1 x 1)
    y  = v + h2                                           intermediate.05.enc_y
    folded[b, z E + e, i, j] = y[b, e, z, i, j]          output.folded (B, Z E, X, Y)

Decoder side (after the 2D decoder, Eq. 10), from the 2D decoder's output input.f
(B, Z E, X, Y), with its own stem parameters (param.dec_stem.*) and the same table T:

    u[b, e, z, i, j] = f[b, z E + e, i, j]               intermediate.06.dec_volume
    h1, a1, h2, y  as above                               intermediate.07-10.dec_*
    logits[b, i, j, z, c] = sum_e y[b, e, z, i, j] T[c, e]   output.logits (B, X, Y, Z, V)

conv1: cross-correlation over the volume (B, E, Z, X, Y) (PyTorch's Conv3d with D = Z,
H = X, W = Y), W (C_out, C_in, kz, kx, ky) = (2, 2, 3, 3, 3), zero padding 1, stride 1, no
bias (GN cancels it); conv2: 1 x 1 x 1, W (2, 2, 1, 1, 1), with bias. GN: GroupNorm with
gcd(E, 8) = 2 groups (one channel each here), eps 1e-5, biased variance, affine gamma/beta
(randomised, not 1/0). swish(u) = u sigmoid(u). Gradients for cotangent.folded and
cotangent.logits (both random): grad.param.table sums the input-side scatter-add (encoder
side) and the tied head (decoder side); grad.input.f is the gradient into the 2D
decoder's output; the class ids are not differentiable. Pitfalls: folding channel e Z + z
instead of z E + e; reading the kernel's axes as (kx, ky, kz) on this (Z, X, Y) volume; a
true convolution (flipped kernel) instead of cross-correlation; GroupNorm with 1 group;
leaving out the identity path (y = h2); only one of the two gradients into the tied
table. Integer arrays (occ) are stored as float64 holding integers. Float32: the default
tolerance (measured: relative error <= 1e-5 on every entry above 1 % of its array's
largest).
"""

from __future__ import annotations

import numpy as np

from ..amvae.class_embedding import (embed_fold_backward, embed_fold_forward,
                                         tied_logits_backward, tied_logits_forward)
from ..amvae.stem3d import Stem3D, folded_from_volume, volume_from_folded

from .registry import case_arrays, register

__all__ = ["stem3d_arrays", "stem3d_outputs"]

SIZES = dict(B=1, X=5, Y=4, Z=3, E=2, V=18)
SIDES = ("enc_stem", "dec_stem")


def _stems(a: dict, dtype) -> dict:
    """The two Stem3D modules with the case's parameters."""
    stems = {}
    for side in SIDES:
        stem = Stem3D(np.random.default_rng(0), SIZES["E"], max_groups=8, dtype=dtype)
        for k in stem.params:
            stem.params[k] = np.asarray(a[f"param.{side}.{k}"], dtype)
        stems[side] = stem
    return stems


def _stem_steps(stem: Stem3D, v: np.ndarray, prefix: str) -> list:
    """The stem's intermediates in forward order (the sub-modules' own forwards)."""
    h1, _ = stem.conv1.forward(v)
    a1, _ = stem.pre2.forward(h1)
    h2, _ = stem.conv2.forward(a1)
    return [(f"{prefix}_h1", h1), (f"{prefix}_a1", a1), (f"{prefix}_h2", h2),
            (f"{prefix}_y", v + h2)]


def stem3d_outputs(a: dict, dtype=np.float64):
    """(outputs {"folded", "logits"}, caches) from the stored inputs and parameters."""
    occ = np.asarray(a["input.occ"]).astype(np.int64)
    table = np.asarray(a["param.table"], dtype)
    f = np.asarray(a["input.f"], dtype)
    stems = _stems(a, dtype)
    x, c_embed = embed_fold_forward(occ, table)
    y_enc, c_enc = stems["enc_stem"].forward(volume_from_folded(x, SIZES["Z"]))
    y_dec, c_dec = stems["dec_stem"].forward(volume_from_folded(f, SIZES["Z"]))
    logits, c_head = tied_logits_forward(folded_from_volume(y_dec), table, SIZES["Z"])
    outputs = {"folded": folded_from_volume(y_enc), "logits": logits}
    return outputs, (stems, x, c_embed, c_enc, c_dec, c_head)


def stem3d_arrays(a: dict, dtype=np.float64) -> dict:
    """The whole case (every key) recomputed from its inputs, params and cotangents."""
    Z = SIZES["Z"]
    outputs, (stems, x, c_embed, c_enc, c_dec, c_head) = stem3d_outputs(a, dtype)
    g_head = tied_logits_backward(np.asarray(a["cotangent.logits"], dtype), c_head)
    d_dec, g_dec = stems["dec_stem"].backward(volume_from_folded(g_head.df, Z), c_dec)
    d_enc, g_enc = stems["enc_stem"].backward(
        volume_from_folded(np.asarray(a["cotangent.folded"], dtype), Z), c_enc)
    dtable = g_head.dtable + embed_fold_backward(folded_from_volume(d_enc["dv"]),
                                                 c_embed).dtable
    v_enc = volume_from_folded(x, Z)
    v_dec = volume_from_folded(np.asarray(a["input.f"], dtype), Z)
    inter = [("enc_volume", v_enc)] + _stem_steps(stems["enc_stem"], v_enc, "enc")
    inter += [("dec_volume", v_dec)] + _stem_steps(stems["dec_stem"], v_dec, "dec")
    # the intermediates come from the sub-modules' forwards: they must give the outputs
    dec_logits = inter[9][1].transpose(0, 3, 4, 2, 1) @ np.asarray(a["param.table"], dtype).T
    if not (np.array_equal(inter[4][1], volume_from_folded(outputs["folded"], Z))
            and np.allclose(dec_logits, outputs["logits"], rtol=1e-12, atol=1e-12)):
        raise AssertionError("stem3d: the intermediates do not reproduce the outputs")
    grad_params = {"table": dtable}
    grad_params.update({f"enc_stem.{k}": v for k, v in g_enc.items()})
    grad_params.update({f"dec_stem.{k}": v for k, v in g_dec.items()})
    keep = lambda kind: {k[len(kind) + 1:]: v for k, v in a.items()  # noqa: E731
                         if k.startswith(kind + ".")}
    return case_arrays(
        inputs=keep("input"), params=keep("param"), cotangents=keep("cotangent"),
        intermediates=inter, outputs=outputs,
        grad_inputs={"f": folded_from_volume(d_dec["dv"])}, grad_params=grad_params)


@register("stem3d", eqs=[8, 10], seed=803,
          description="3D-convolution stem (--encoder 3d): class grid -> embedding volume -> "
                      "stem -> fold (encoder side); 2D decoder output -> unfold -> stem -> "
                      "tied head (decoder side); 5x4x3 grid, E=2")
def stem3d_case(rng: np.random.Generator) -> dict:
    B, X, Y, Z, E, V = (SIZES[k] for k in "B X Y Z E V".split())
    a = {"input.occ": rng.integers(0, V, size=(B, X, Y, Z)).astype(np.float64),
         "input.f": rng.standard_normal((B, Z * E, X, Y)),
         "param.table": rng.standard_normal((V, E))}
    for side in SIDES:
        stem = Stem3D(rng, E, max_groups=8, dtype=np.float64)
        for k, v in stem.params.items():     # non-trivial norms and biases are exercised too
            a[f"param.{side}.{k}"] = v + 0.3 * rng.standard_normal(v.shape)
    a["cotangent.folded"] = rng.standard_normal((B, Z * E, X, Y))
    a["cotangent.logits"] = rng.standard_normal((B, X, Y, Z, V))
    return stem3d_arrays(a)
