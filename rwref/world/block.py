"""One block of a sub-world model (Eq. 18): pre-norm temporal attention, then an FFN.

For S sequences of T frames with C channels (a sequence is one spatial position of
one scale of one sample, or the ego token of one sample):

    h = x + TA(LN_1(x))                       causal multi-head temporal attention
    y = h + FFN(LN_2(h)),   FFN(u) = W_2 gelu(W_1 u + b_1) + b_2      (hidden = mult * C)

Backward, in reverse (the residual adds the identity to each branch's Jacobian):

    dh = dy + LN_2^T(FFN^T(dy))
    dx = dh + LN_1^T(TA^T(dh))

Everything except TA acts per token (per frame), and TA is causal, so the output
at frame t depends on the inputs at frames <= t only. Shapes: x (S, T, C) -> y
(S, T, C), or x (B, T, P, C) -> y (B, T, P, C): time is axis 1 either way. No
non-differentiable points (GELU is the smooth erf form).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..nn.activations import GeluCache
from ..nn.backend import resolve_ops
from ..core.checks import check_array
from ..nn.layer_norm import LayerNorm, LayerNormCache
from ..nn.linear import Linear, LinearCache
from ..nn.module import Module, prefix_grads

from .temporal_mha import TemporalSelfAttention, TemporalSelfAttentionCache

__all__ = ["FeedForward", "FeedForwardCache", "TemporalBlock", "TemporalBlockCache"]


class FeedForwardCache(NamedTuple):
    fc1: LinearCache
    act: GeluCache
    fc2: LinearCache


class FeedForward(Module):
    """u (..., C) -> W_2 gelu(W_1 u + b_1) + b_2. params: fc1.W (mC, C), fc1.b, fc2.W (C, mC), fc2.b."""

    def __init__(self, rng: np.random.Generator, channels: int, mult: int = 4, dtype=np.float32,
                 kernel: str = "numba"):
        super().__init__()
        self.ops = resolve_ops(kernel)        # the fused kernels or their reference twins
        self.add("fc1", Linear(rng, channels, mult * channels, dtype=dtype))
        self.add("fc2", Linear(rng, mult * channels, channels, dtype=dtype))

    def forward(self, u):
        a, c1 = self.fc1.forward(u)
        g, ca = self.ops.gelu_forward(a)
        y, c2 = self.fc2.forward(g)
        return y, FeedForwardCache(c1, ca, c2)

    def backward(self, dy, cache: FeedForwardCache):
        dg, g2 = self.fc2.backward(dy, cache.fc2)
        da = self.ops.gelu_backward(dg["dx"], cache.act).dx
        du, g1 = self.fc1.backward(da, cache.fc1)
        return {"du": du["dx"]}, {**prefix_grads("fc1", g1), **prefix_grads("fc2", g2)}


class TemporalBlockCache(NamedTuple):
    ln1: LayerNormCache
    attn: TemporalSelfAttentionCache
    ln2: LayerNormCache
    ffn: FeedForwardCache


class TemporalBlock(Module):
    """Pre-norm causal temporal attention + FFN with residuals. x (S, T, C) -> y (S, T, C).

    params: ln1.*, attn.qkv.*, attn.out.*, ln2.*, ffn.fc1.*, ffn.fc2.*
    """

    def __init__(self, rng: np.random.Generator, channels: int, heads: int, ffn_mult: int = 4,
                 kernel: str = "numba", dtype=np.float32):
        super().__init__()
        self.channels = channels
        self.add("ln1", LayerNorm(channels, dtype=dtype, ops=resolve_ops(kernel)))
        self.add("attn", TemporalSelfAttention(rng, channels, heads, kernel=kernel, dtype=dtype))
        self.add("ln2", LayerNorm(channels, dtype=dtype, ops=resolve_ops(kernel)))
        self.add("ffn", FeedForward(rng, channels, ffn_mult, dtype=dtype, kernel=kernel))
        # The residual branches end in a linear map; starting them small keeps the
        # stack close to the identity at initialisation (GPT-2's scaled init).
        for name in ("attn.out.W", "ffn.fc2.W"):
            self.params[name] = (self.params[name] * 0.5).astype(dtype)

    def forward(self, x):
        """x (S, T, C) or (B, T, P, C) -> (y like x, cache)."""
        if x.ndim not in (3, 4):
            raise ValueError(f"TemporalBlock: x must be (S, T, C) or (B, T, P, C), got {x.shape}")
        check_array("x", x, (None,) * (x.ndim - 1) + (self.channels,))
        n1, c_ln1 = self.ln1.forward(x)
        a, c_attn = self.attn.forward(n1)
        h = x + a
        n2, c_ln2 = self.ln2.forward(h)
        f, c_ffn = self.ffn.forward(n2)
        return h + f, TemporalBlockCache(c_ln1, c_attn, c_ln2, c_ffn)

    def infer(self, x, past=None):
        """:meth:`forward` for the newest frames x (S, Tn, C), with the attention's
        key/value cache ``past`` (see ``TemporalSelfAttention.infer``). Returns
        (y (S, Tn, C), the updated cache)."""
        check_array("x", x, ("S", "T", self.channels))
        n1, _ = self.ln1.forward(x)
        a, past = self.attn.infer(n1, past)
        h = x + a
        n2, _ = self.ln2.forward(h)
        f, _ = self.ffn.forward(n2)
        return h + f, past

    def backward(self, dy, cache: TemporalBlockCache):
        dn2, g_ffn = self.ffn.backward(dy, cache.ffn)
        dh_ln, g_ln2 = self.ln2.backward(dn2["du"], cache.ln2)
        dh = dy + dh_ln["dx"]
        dn1, g_attn = self.attn.backward(dh, cache.attn)
        dx_ln, g_ln1 = self.ln1.backward(dn1["dx"], cache.ln1)
        dx = dh + dx_ln["dx"]
        grads = {**prefix_grads("ln1", g_ln1), **prefix_grads("attn", g_attn),
                 **prefix_grads("ln2", g_ln2), **prefix_grads("ffn", g_ffn)}
        return {"dx": dx}, grads
