"""The class embedding with height folded into channels, and the output head tied to it.

This is how OccWorld's VQ-VAE reads and writes occupancy with a 2D network (Eq. 8, 10).

(a) Input side. o (B, X, Y, Z) holds class ids in [0, V) (V = 18 classes, or 2 for
the binary air volume of Eq. 12); the table T (V, E) holds one E-vector per class.

    x[b, z E + e, i, j] = T[o[b, i, j, z], e]          x (B, Z E, X, Y)

i.e. embed every voxel, then fold the height axis into the channels (height-major:
channel z E + e). Backward: unfold dx back to (B, X, Y, Z, E) and scatter-add rows
into the table (``rwref.nn.embedding``):  dT[v] += sum over voxels with o = v of dx.

(b) Output side (the tied head). The decoder returns f (B, Z E, X, Y); the logit of
class c at voxel (i, j, z) is the dot product of the voxel's height slice with c's
embedding, the *same* table T (no separate output weights, no bias):

    logits[b, i, j, z, c] = sum_e f[b, z E + e, i, j] T[c, e]      logits (B, X, Y, Z, V)

Backward, with F[b, i, j, z, e] = f[b, z E + e, i, j] (the unfolded view):

    dF = dlogits T                (B, X, Y, Z, E), folded back into df (B, Z E, X, Y)
    dT = sum_{b,i,j,z} dlogits[..., c] F[..., e]  = dlogits_2d^T F_2d     (V, E)

Because T is used on both sides, a model's total dT is the *sum* of the input-side
scatter-add and the head's dT (docs/derivations/resblock.md, "tied head"). Both maps
are linear in T (and in f): no non-differentiable points; the class ids are not
differentiable.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array, check_shape
from ..nn.embedding import embedding_backward, embedding_forward

__all__ = ["embed_fold_forward", "embed_fold_backward", "EmbedFoldCache", "EmbedFoldGrads",
           "tied_logits_forward", "tied_logits_backward", "TiedLogitsCache", "TiedLogitsGrads",
           "fold_height", "unfold_height"]


def unfold_height(f: np.ndarray, Z: int) -> np.ndarray:
    """(B, Z E, X, Y) -> (B, X, Y, Z, E): channel z E + e -> [..., z, e]."""
    B, ZE, X, Y = f.shape
    if ZE % Z:
        raise ValueError(f"f: {ZE} channels are not a multiple of the height Z={Z}")
    return f.reshape(B, Z, ZE // Z, X, Y).transpose(0, 3, 4, 1, 2)


def fold_height(a: np.ndarray) -> np.ndarray:
    """(B, X, Y, Z, E) -> (B, Z E, X, Y) (contiguous), the inverse of :func:`unfold_height`."""
    B, X, Y, Z, E = a.shape
    return np.ascontiguousarray(a.transpose(0, 3, 4, 1, 2).reshape(B, Z * E, X, Y))


class EmbedFoldCache(NamedTuple):
    embed: tuple           # EmbeddingCache
    Z: int


class EmbedFoldGrads(NamedTuple):
    dtable: np.ndarray


def embed_fold_forward(o: np.ndarray, table: np.ndarray):
    """o (B, X, Y, Z) int in [0, V), table (V, E) -> x (B, Z E, X, Y)."""
    check_shape("o", o, (None, None, None, None))
    check_array("table", table, ("V", "E"))
    e, c_embed = embedding_forward(o, table)          # (B, X, Y, Z, E)
    return fold_height(e), EmbedFoldCache(c_embed, o.shape[3])


def embed_fold_backward(dx: np.ndarray, cache: EmbedFoldCache) -> EmbedFoldGrads:
    """dx (B, Z E, X, Y) -> dtable (V, E) (scatter-add of the unfolded rows)."""
    indices = cache.embed.indices
    B, X, Y, Z = indices.shape
    check_array("dx", dx, (B, Z * cache.embed.table_shape[1], X, Y), finite=False)
    return EmbedFoldGrads(embedding_backward(unfold_height(dx, Z), cache.embed).dtable)


class TiedLogitsCache(NamedTuple):
    F: np.ndarray          # (B, X, Y, Z, E) the unfolded decoder features
    table: np.ndarray      # (V, E)
    f_shape: tuple         # (B, Z E, X, Y)


class TiedLogitsGrads(NamedTuple):
    df: np.ndarray
    dtable: np.ndarray


def tied_logits_forward(f: np.ndarray, table: np.ndarray, Z: int):
    """f (B, Z E, X, Y), table (V, E) -> logits (B, X, Y, Z, V) = F T^T."""
    dims = check_array("table", table, ("V", "E"))
    check_array("f", f, (None, Z * dims["E"], None, None))
    F = np.ascontiguousarray(unfold_height(f, Z))    # (B, X, Y, Z, E)
    logits = F @ table.T
    return logits, TiedLogitsCache(F, table, f.shape)


def tied_logits_backward(dlogits: np.ndarray, cache: TiedLogitsCache) -> TiedLogitsGrads:
    """df = fold(dlogits T); dtable = dlogits_2d^T F_2d."""
    F, table, _ = cache
    check_array("dlogits", dlogits, F.shape[:-1] + (table.shape[0],), finite=False)
    df = fold_height(dlogits @ table)
    dtable = dlogits.reshape(-1, table.shape[0]).T @ F.reshape(-1, table.shape[1])
    return TiedLogitsGrads(df, dtable)
