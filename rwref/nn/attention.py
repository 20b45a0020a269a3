"""Scaled dot-product attention and multi-head attention (the core of Eq. 18).

(a) ``attention_forward(q, k, v, causal, mask)`` on per-head arrays

    q (B, Hd, Tq, d), k (B, Hd, Tk, d), v (B, Hd, Tk, d) -> out (B, Hd, Tq, d)

    S = q k^T / sqrt(d)                         scores        (B, Hd, Tq, Tk)
    S[i, j] = -inf where key j is not allowed for query i
    P = softmax(S) over j                       weights       (B, Hd, Tq, Tk)
    out = P v

Allowed keys: ``mask`` is a bool array broadcastable to (B, Hd, Tq, Tk) with
True = "query i may attend to key j" (PyTorch's boolean ``attn_mask``
convention). ``causal=True`` additionally forbids j > i (a query sees its own
time step and the past; needs Tq == Tk). Every query must keep >= 1 key,
otherwise its softmax is undefined and we raise.

Backward (docs/derivations/attention.md):

    dv = P^T dout
    dP = dout v^T
    dS = P * (dP - rowsum(dP * P))              softmax backward, per query row
    dq = dS k / sqrt(d),    dk = dS^T q / sqrt(d)

Masked entries have P = 0 and therefore dS = 0: no gradient flows through a
forbidden (query, key) pair, and the mask itself is not differentiable.
This (B, Hd, T, d) contract is also the one of the Numba temporal-attention
kernel of the world model (there B is the number of spatial positions and T
the frames); the NumPy code here is its reference.

(b) ``MultiHeadAttention``: x (B, T, C) with C = heads * d. Linear projections
q = x Wq^T + bq, k = ctx Wk^T + bk, v = ctx Wv^T + bv (ctx = x for
self-attention), split channel c = h d + j into head h, feature j; attention per
head; merge heads back into C channels; y = o Wo^T + bo.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from .linear import LinearCache, linear_backward, linear_forward
from .module import Module, init_uniform_fan_in
from .softmax import stable_softmax

__all__ = ["attention_forward", "attention_backward", "AttentionCache", "AttentionGrads",
           "allowed_keys", "MultiHeadAttention", "MultiHeadAttentionCache",
           "split_heads", "merge_heads"]


class AttentionCache(NamedTuple):
    q: np.ndarray          # (B, Hd, Tq, d)
    k: np.ndarray          # (B, Hd, Tk, d)
    v: np.ndarray          # (B, Hd, Tk, d)
    P: np.ndarray          # (B, Hd, Tq, Tk) attention weights (0 where masked)
    scale: float           # 1 / sqrt(d)


class AttentionGrads(NamedTuple):
    dq: np.ndarray
    dk: np.ndarray
    dv: np.ndarray


def allowed_keys(Tq: int, Tk: int, causal: bool, mask: np.ndarray | None) -> np.ndarray | None:
    """The bool array (broadcastable to (B, Hd, Tq, Tk)) of allowed (query, key) pairs.

    Returns None when everything is allowed. Causal keeps j <= i: the lower
    triangle including the diagonal.
    """
    allowed = None
    if causal:
        if Tq != Tk:
            raise ValueError(f"attention: causal=True needs Tq == Tk (query i and key i are the "
                             f"same time step), got Tq={Tq}, Tk={Tk}")
        allowed = np.tri(Tq, Tk, dtype=bool)         # [i, j] = (j <= i)
    if mask is not None:
        allowed = mask if allowed is None else (mask & allowed)
    return allowed


def _check_mask(mask, full_shape: tuple) -> None:
    if not isinstance(mask, np.ndarray):
        raise TypeError(f"mask: expected a numpy bool array, got {type(mask).__name__}")
    if mask.dtype != np.bool_:
        raise TypeError(f"mask: expected dtype bool (True = may attend), got {mask.dtype}; "
                        "additive float masks are not supported")
    if mask.ndim > 4:
        raise ValueError(f"mask: shape {mask.shape} has more than 4 dims")
    try:
        if np.broadcast_shapes(mask.shape, full_shape) != full_shape:
            raise ValueError
    except ValueError:
        raise ValueError(f"mask: shape {mask.shape} does not broadcast to (B, Hd, Tq, Tk) = "
                         f"{full_shape}") from None


def attention_forward(q: np.ndarray, k: np.ndarray, v: np.ndarray, causal: bool = False,
                      mask: np.ndarray | None = None):
    """out = softmax(q k^T / sqrt(d) + masking) v.

    q (B, Hd, Tq, d), k (B, Hd, Tk, d), v (B, Hd, Tk, d) -> out (B, Hd, Tq, d).
    mask: bool, broadcastable to (B, Hd, Tq, Tk), True = may attend. causal: j <= i.
    """
    dims = check_array("q", q, ("B", "Hd", "Tq", "d"))
    check_array("k", k, ("B", "Hd", "Tk", "d"), dims)
    check_array("v", v, ("B", "Hd", "Tk", "d"), dims)
    B, Hd, Tq, d = q.shape
    Tk = k.shape[2]
    if Tk == 0 or d == 0:
        raise ValueError(f"attention: need Tk >= 1 and d >= 1, got k shape {k.shape}")
    if mask is not None:
        _check_mask(mask, (B, Hd, Tq, Tk))
    allowed = allowed_keys(Tq, Tk, causal, mask)
    scale = 1.0 / math.sqrt(d)
    # In-place updates below keep the (B, Hd, Tq, Tk) temporaries few: at the
    # world model's sizes each one is ~20 MB.
    S = q @ k.swapaxes(-1, -2)                       # (B, Hd, Tq, Tk)
    S *= scale
    if allowed is not None:
        full = np.broadcast_to(allowed, S.shape)
        empty = ~full.any(axis=-1)
        if empty.any():
            where = tuple(int(i) for i in np.argwhere(empty)[0])
            raise ValueError(f"attention: query (b, head, i) = {where} has no allowed key; "
                             "its softmax is undefined")
        np.copyto(S, -np.inf, where=~full)
    P = stable_softmax(S, axis=-1)                   # exactly 0 where masked
    out = P @ v
    return out, AttentionCache(q, k, v, P, scale)


def attention_backward(dout: np.ndarray, cache: AttentionCache) -> AttentionGrads:
    """dv = P^T dout; dS = P (dP - rowsum(dP P)) with dP = dout v^T; dq, dk from dS."""
    q, k, v, P, scale = cache
    check_array("dout", dout, q.shape, finite=False)
    dv = P.swapaxes(-1, -2) @ dout                   # (B, Hd, Tk, d)
    dP = dout @ v.swapaxes(-1, -2)                   # (B, Hd, Tq, Tk)
    # dS = P * (dP - rowsum(dP * P)), computed in place in dP's buffer.
    row = np.einsum("...ij,...ij->...i", dP, P)      # rowsum(dP * P) without a temporary
    dS = dP
    dS -= row[..., None]
    dS *= P
    dq = (dS @ k) * scale
    dk = (dS.swapaxes(-1, -2) @ q) * scale
    return AttentionGrads(dq, dk, dv)


# ------------------------------------------------------------ multi-head attention

def split_heads(a: np.ndarray, heads: int) -> np.ndarray:
    """(B, T, C) -> (B, heads, T, d) with channel c = h * d + j."""
    B, T, C = a.shape
    return a.reshape(B, T, heads, C // heads).transpose(0, 2, 1, 3)


def merge_heads(a: np.ndarray) -> np.ndarray:
    """(B, heads, T, d) -> (B, T, heads * d); the inverse of :func:`split_heads`."""
    B, H, T, d = a.shape
    return a.transpose(0, 2, 1, 3).reshape(B, T, H * d)


class MultiHeadAttentionCache(NamedTuple):
    q_lin: LinearCache
    k_lin: LinearCache
    v_lin: LinearCache
    attn: AttentionCache
    o_lin: LinearCache
    self_attention: bool   # True: k, v came from x, so dx collects three paths


class MultiHeadAttention(Module):
    """Multi-head attention over x (B, T, C), C = heads * d.

    params: Wq, Wk, Wv, Wo (C, C) and bq, bk, bv, bo (C,) (biases if ``bias``).
    ``forward(x, context=None, mask=None)``: with ``context`` (B, Tk, C) keys and
    values come from it (cross-attention), else from x (self-attention).
    ``causal`` is fixed at construction (the world model's temporal attention
    is always causal). The backward returns dx (and dcontext).
    """

    def __init__(self, rng: np.random.Generator, channels: int, heads: int, bias: bool = True,
                 causal: bool = False, dtype=np.float32):
        super().__init__()
        if heads < 1 or channels % heads != 0:
            raise ValueError(f"MultiHeadAttention: channels C={channels} must be a positive "
                             f"multiple of heads={heads} (C = heads * d)")
        self.channels, self.heads, self.causal, self.bias = channels, heads, causal, bias
        for name in ("q", "k", "v", "o"):
            self.params["W" + name] = init_uniform_fan_in(rng, (channels, channels), channels,
                                                          dtype)
            if bias:
                self.params["b" + name] = np.zeros(channels, dtype)

    def _linear(self, name, a):
        return linear_forward(a, self.params["W" + name], self.params.get("b" + name))

    def forward(self, x, context=None, mask=None):
        dims = check_array("x", x, ("B", "T", self.channels))
        self_attention = context is None
        if self_attention:
            context = x
        else:
            check_array("context", context, ("B", None, self.channels), dims)
        q, q_lin = self._linear("q", x)
        k, k_lin = self._linear("k", context)
        v, v_lin = self._linear("v", context)
        h = self.heads
        o, attn = attention_forward(split_heads(q, h), split_heads(k, h), split_heads(v, h),
                                    causal=self.causal, mask=mask)
        y, o_lin = self._linear("o", merge_heads(o))
        return y, MultiHeadAttentionCache(q_lin, k_lin, v_lin, attn, o_lin, self_attention)

    def backward(self, dy, cache: MultiHeadAttentionCache):
        grads = {}

        def lin_back(name, d, lin_cache):
            g = linear_backward(d, lin_cache)
            grads["W" + name] = g.dW
            if self.bias:
                grads["b" + name] = g.db
            return g.dx

        do = lin_back("o", dy, cache.o_lin)                      # (B, T, C)
        ga = attention_backward(split_heads(do, self.heads), cache.attn)
        dx = lin_back("q", merge_heads(ga.dq), cache.q_lin)
        dctx = (lin_back("k", merge_heads(ga.dk), cache.k_lin)
                + lin_back("v", merge_heads(ga.dv), cache.v_lin))
        if cache.self_attention:
            return {"dx": dx + dctx}, grads                      # x fed q, k and v
        return {"dx": dx, "dcontext": dctx}, grads
