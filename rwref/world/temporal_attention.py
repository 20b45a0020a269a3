"""Masked (causal) temporal attention, Eq. 18: the NumPy reference.

At every spatial position j of scale i the world model attends along time only:

    z^_{j,i}^{T+1} = TA(z_{j,i}^T, ..., z_{j,i}^{T-t})

which is scaled dot-product attention with a causal mask over the T frames of
one position, for every (position, head) pair independently:

    S[a, b] = q_a . k_b / sqrt(d)   for b <= a   (frame a sees frames 0..a)
    P[a, :] = softmax(S[a, :]),     out[a] = sum_b P[a, b] v_b

Backward (docs/derivations/attention.md):

    dv_b = sum_a P[a, b] dout_a,  dP[a, b] = dout_a . v_b
    dS[a, b] = P[a, b] (dP[a, b] - sum_c P[a, c] dP[a, c])
    dq_a = sum_b dS[a, b] k_b / sqrt(d),  dk_b = sum_a dS[a, b] q_a / sqrt(d)

Shapes: q, k, v (B, Hd, T, d) with B = positions -> out (B, Hd, T, d). The reference
is the library's attention, ``rwref.nn.attention.attention_forward(q, k, v,
causal=True)`` and its backward, with this stage's entry checks and cache.

Its Numba twin, ``rwref.world.fast.temporal_attention_numba``, has the same contract
(the same checks, the same :class:`TemporalAttentionCache`) and is tied to it by the
parity tests in ``tests/world/fast/``; ``rwref.world.temporal_mha.KERNELS`` is how the
world model chooses between the two.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..nn.attention import AttentionCache, AttentionGrads, attention_backward, attention_forward
from ..core.checks import check_array

__all__ = ["temporal_attention_forward_numpy", "temporal_attention_backward_numpy",
           "TemporalAttentionCache", "check_temporal_attention_inputs"]


class TemporalAttentionCache(NamedTuple):
    q: np.ndarray
    k: np.ndarray
    v: np.ndarray
    P: np.ndarray      # (B, Hd, T, T) causal weights, 0 above the diagonal
    scale: float


def check_temporal_attention_inputs(q, k, v, finite: bool) -> None:
    """q, k, v of one shape (B, Hd, T, d) and one dtype; with ``finite``, no NaN or inf."""
    dims = check_array("q", q, ("B", "Hd", "T", "d"), finite=finite)
    check_array("k", k, ("B", "Hd", "T", "d"), dims, finite=finite)
    check_array("v", v, ("B", "Hd", "T", "d"), dims, finite=finite)
    if q.dtype != k.dtype or q.dtype != v.dtype:
        raise TypeError(f"q, k, v must share a dtype, got {q.dtype}, {k.dtype}, {v.dtype}")


def temporal_attention_forward_numpy(q, k, v):
    """Causal attention over T per (position, head). Returns (out, cache)."""
    check_temporal_attention_inputs(q, k, v, finite=True)
    out, c = attention_forward(q, k, v, causal=True)
    return out, TemporalAttentionCache(c.q, c.k, c.v, c.P, c.scale)


def temporal_attention_backward_numpy(dout, cache: TemporalAttentionCache) -> AttentionGrads:
    """Gradients (dq, dk, dv) of the causal temporal attention."""
    return attention_backward(dout, AttentionCache(cache.q, cache.k, cache.v, cache.P, cache.scale))
