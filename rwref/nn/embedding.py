"""Embedding lookup: out[...] = table[indices[...]].

Forward:   out[n, :] = table[idx[n], :]          for every position n of ``indices``
Backward:  dtable[v, :] = sum_{n : idx[n] = v} dout[n, :]

The backward is a *scatter-add*: a row index that appears several times
collects the sum of all its cotangents. ``dtable[idx] += dout`` would be wrong:
with a repeated index, NumPy's buffered fancy-index ``+=`` applies only one of
the additions. ``np.add.at`` is the unbuffered version, which accumulates.

Shapes: indices (...) integer in [0, V), table (V, D) -> out (..., D).
The indices are not differentiable. Used by the class embedding of the
AM-VAE / VQ-VAE encoder (Eq. 8) and by the world model's code lookup (Eq. 17).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array, check_shape
from .module import Module, init_normal

__all__ = ["embedding_forward", "embedding_backward", "EmbeddingCache", "EmbeddingGrads",
           "Embedding", "check_indices"]


class EmbeddingCache(NamedTuple):
    indices: np.ndarray
    table_shape: tuple     # (V, D)
    dtype: np.dtype


class EmbeddingGrads(NamedTuple):
    dtable: np.ndarray


def check_indices(name: str, indices, size: int) -> None:
    """Raise unless ``indices`` is an integer array with every entry in [0, size).

    Booleans are rejected on purpose: ``table[mask]`` would silently select rows
    instead of looking them up. Negative indices are rejected too: NumPy would
    wrap them around to the end of the table.
    """
    if not isinstance(indices, np.ndarray):
        raise TypeError(f"{name}: expected a numpy integer array, got {type(indices).__name__}")
    if indices.dtype.kind not in "iu":
        raise TypeError(f"{name}: expected an integer dtype, got {indices.dtype}")
    if indices.size and (indices.min() < 0 or indices.max() >= size):
        bad = (indices < 0) | (indices >= size)
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name}: index {int(indices[where])} at position {where} is outside "
                         f"[0, {size}) (table has V={size} rows)")


def embedding_forward(indices: np.ndarray, table: np.ndarray):
    """out = table[indices]. indices (...) int in [0, V), table (V, D) -> out (..., D)."""
    check_array("table", table, ("V", "D"))
    check_indices("indices", indices, table.shape[0])
    out = table[indices]
    return out, EmbeddingCache(indices, table.shape, table.dtype)


def embedding_backward(dout: np.ndarray, cache: EmbeddingCache) -> EmbeddingGrads:
    """dtable[v] = sum of dout over the positions whose index is v (scatter-add)."""
    indices, (V, D), dtype = cache
    check_shape("dout", dout, indices.shape + (D,))
    dtable = np.zeros((V, D), dtype=np.result_type(dtype, dout.dtype))
    # np.add.at accumulates repeated indices (a plain `+=` would not).
    np.add.at(dtable, indices.reshape(-1), dout.reshape(-1, D))
    return EmbeddingGrads(dtable)


class Embedding(Module):
    """params: table (V, D), initialised N(0, std^2) (std = 1 as in PyTorch)."""

    def __init__(self, rng: np.random.Generator, num_embeddings: int, dim: int,
                 std: float = 1.0, dtype=np.float32):
        super().__init__()
        self.params["table"] = init_normal(rng, (num_embeddings, dim), std, dtype)

    def forward(self, indices):
        return embedding_forward(indices, self.params["table"])

    def backward(self, dout, cache):
        g = embedding_backward(dout, cache)
        return {}, {"table": g.dtable}
