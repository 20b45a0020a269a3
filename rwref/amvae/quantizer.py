"""Vector quantisation with a straight-through gradient (Eq. 9).

Forward (nearest code in squared Euclidean distance):

    k*(n) = argmin_k || z_n - c_k ||^2 = argmin_k ( ||c_k||^2 - 2 z_n . c_k )
    z_q[n] = c[k*(n)]

Backward (straight-through estimator, van den Oord et al. 2017): the decoder's
gradient passes to the encoder unchanged,

    dz = dz_q,        dcodebook = 0  (from this path)

The codebook learns only through the codebook term of Eq. 15
(``rwref.nn.vq_losses``). The straight-through step is a *definition*, not a
derivative (argmin is piecewise constant), so it is tested as a spec.
Non-differentiable points: ties in the argmin (broken towards the lower index).

Shapes: z (N, D), codebook (K, D) -> z_q (N, D), indices (N,) int64.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array

__all__ = ["quantize_forward", "quantize_backward", "QuantizeCache", "QuantizeGrads",
           "nearest_codes", "codebook_usage", "CodebookUsage", "restart_dead_codes"]


class QuantizeCache(NamedTuple):
    indices: np.ndarray
    num_codes: int


class QuantizeGrads(NamedTuple):
    dz: np.ndarray
    dcodebook: np.ndarray


def nearest_codes(z: np.ndarray, codebook: np.ndarray) -> np.ndarray:
    """(N,) index of the nearest code; one BLAS matmul for the cross term."""
    dims = check_array("codebook", codebook, ("K", "D"))
    check_array("z", z, ("N", "D"), dims)
    # ||z||^2 is the same for every code, so it does not change the argmin.
    scores = (codebook * codebook).sum(axis=1)[None, :] - 2.0 * (z @ codebook.T)
    return np.argmin(scores, axis=1).astype(np.int64)


def quantize_forward(z: np.ndarray, codebook: np.ndarray):
    """z_q = codebook[argmin_k ||z - c_k||^2]; returns ((z_q, indices), cache)."""
    indices = nearest_codes(z, codebook)
    z_q = codebook[indices]
    return (z_q, indices), QuantizeCache(indices, codebook.shape[0])


def quantize_backward(dz_q: np.ndarray, cache: QuantizeCache, codebook_shape: tuple | None = None
                      ) -> QuantizeGrads:
    """Straight-through: dz = dz_q; the codebook gets no gradient from this path."""
    if dz_q.shape[0] != cache.indices.shape[0]:
        raise ValueError(f"dz_q: {dz_q.shape[0]} rows, forward had {cache.indices.shape[0]}")
    shape = codebook_shape or (cache.num_codes, dz_q.shape[1])
    return QuantizeGrads(dz_q.copy(), np.zeros(shape, dtype=dz_q.dtype))


class CodebookUsage(NamedTuple):
    counts: np.ndarray     # (K,) how often each code was chosen
    perplexity: float      # exp(entropy of the usage distribution); K when uniform, 1 when collapsed
    dead: int              # codes never chosen


def codebook_usage(indices: np.ndarray, num_codes: int) -> CodebookUsage:
    counts = np.bincount(np.asarray(indices).ravel(), minlength=num_codes)
    if counts.size != num_codes:
        raise ValueError(f"indices reach {counts.size - 1} >= num_codes={num_codes}")
    p = counts / max(counts.sum(), 1)
    nz = p[p > 0]
    return CodebookUsage(counts, float(np.exp(-(nz * np.log(nz)).sum())), int((counts == 0).sum()))


def restart_dead_codes(codebook: np.ndarray, counts: np.ndarray, z: np.ndarray,
                       rng: np.random.Generator) -> int:
    """Optional (off by default in training): move unused codes onto random
    encoder outputs of the batch, in place. Returns how many were restarted."""
    dead = np.nonzero(counts == 0)[0]
    if dead.size == 0 or z.shape[0] == 0:
        return 0
    pick = rng.integers(0, z.shape[0], size=dead.size)
    codebook[dead] = z[pick]
    return int(dead.size)
