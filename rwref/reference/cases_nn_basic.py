"""Reference cases for the basic ``rwref.nn`` ops (DESIGN.md §8).

* ``group_norm``: GroupNorm with B=2, C=6, G=3 on 5 x 4 maps, random affine.
* ``attention``: causal scaled dot-product attention, B=2, heads=2, T=5, d=4
  (the (B, Hd, T, d) contract of the world model's temporal attention, Eq. 18).

Each stores the inputs, a fixed cotangent, the intermediates a cross-checker
needs to locate the first divergence, the outputs and every gradient, float64.
"""

from __future__ import annotations

import numpy as np

from ..nn.attention import attention_backward, attention_forward
from ..nn.group_norm import group_norm_backward, group_norm_forward

from .registry import case_arrays, register


@register("group_norm", eqs=[], seed=101,
          description="GroupNorm B=2 C=6 G=3 on 5x4 maps, eps=1e-5, random gamma/beta")
def group_norm_case(rng: np.random.Generator) -> dict:
    B, C, G, H, W = 2, 6, 3, 5, 4
    x = rng.standard_normal((B, C, H, W)) * 2.0 + 0.5
    gamma = rng.standard_normal(C)
    beta = rng.standard_normal(C)
    dy = rng.standard_normal((B, C, H, W))
    y, cache = group_norm_forward(x, gamma, beta, G, eps=1e-5)
    g = group_norm_backward(dy, cache)
    return case_arrays(
        inputs={"x": x}, params={"gamma": gamma, "beta": beta}, cotangents={"y": dy},
        intermediates=[("mean", cache.mean),      # (B, G)
                       ("rstd", cache.rstd),      # (B, G) 1 / sqrt(var + eps)
                       ("xhat", cache.xhat)],     # normalised x before the affine
        outputs={"y": y},
        grad_inputs={"x": g.dx}, grad_params={"gamma": g.dgamma, "beta": g.dbeta})


@register("attention", eqs=[18], seed=102,
          description="causal scaled dot-product attention B=2 heads=2 T=5 d=4")
def attention_case(rng: np.random.Generator) -> dict:
    B, Hd, T, d = 2, 2, 5, 4
    q = rng.standard_normal((B, Hd, T, d))
    k = rng.standard_normal((B, Hd, T, d))
    v = rng.standard_normal((B, Hd, T, d))
    dout = rng.standard_normal((B, Hd, T, d))
    out, cache = attention_forward(q, k, v, causal=True)
    g = attention_backward(dout, cache)
    return case_arrays(
        inputs={"q": q, "k": k, "v": v}, cotangents={"out": dout},
        # Raw scaled scores q k^T / sqrt(d) before the causal mask (kept finite;
        # the mask sets j > i to -inf before the softmax).
        intermediates=[("scores", (q @ k.swapaxes(-1, -2)) / np.sqrt(d)),
                       ("P", cache.P)],           # attention weights, 0 for j > i
        outputs={"out": out},
        grad_inputs={"q": g.dq, "k": g.dk, "v": g.dv})
