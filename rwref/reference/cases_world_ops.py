"""Reference cases of the world model's ops (Eq. 18, 20), float64.

``temporal_attention_block``: one :class:`rwref.world.block.TemporalBlock` (the unit every
sub-world model and the ego head stack), S = 3 sequences (spatial positions) of T = 5
frames, C = 8 channels, 2 heads of d = 4, FFN hidden 2C, the Numba attention kernel:

    n1 = LN_1(x)                                 LayerNorm over C, eps 1e-5, biased variance
    [q | k | v] = n1 W_qkv^T + b_qkv             qkv (S, T, 3C): q first, then k, then v
    q_h = q[..., h d:(h+1) d]                    split heads: channel c = h d + j
    P_h = softmax(q_h k_h^T / sqrt(d) + causal mask),  o_h = P_h v_h   (frame t sees 0..t)
    h   = x + merge(o) W_o^T + b_o
    y   = h + W_2 gelu(W_1 LN_2(h) + b_1) + b_2  gelu = the exact erf form, not tanh
with random LayerNorm gains/offsets and biases (so that none is the identity / zero).
Intermediates: ln1 (S, T, C), qkv (S, T, 3C), q, k, v (S, Hd, T, d), P (S, Hd, T, T),
attn_merged (S, T, C) (heads merged, before W_o), attn_out (S, T, C), h, ln2, ffn_pre
(S, T, 2C) (before gelu), ffn_act, ffn_out; output y; grad.input.x and grad.param.<name>
(the block's parameter names; Linear W is (C_out, C_in), y = x W^T + b). Pitfalls: no
mask or a transposed one (frames see the future: without a mask every frame but the
last changes), scale 1/d or 1/sqrt(C) instead of 1/sqrt(d), heads split as c = j Hd + h, tanh
GELU (errors ~1e-3), LayerNorm with the unbiased variance, post-norm instead of pre-norm.

``attention_kernel_masked``: the Numba kernel
:func:`rwref.world.fast.temporal_attention_numba.temporal_attention_forward/backward` alone
(NumPy reference: ``rwref.world.temporal_attention``) on q, k, v (B=2 positions,
Hd=2, T=6, d=16: the world model's head width, the kernel's 16-lane path), scale
1/sqrt(d). Intermediates: scores (B, Hd, T, T) = q k^T / sqrt(d) *before* the mask (all
entries finite; the mask replaces those with b > a by -inf), allowed (T, T) (1 where key b
<= query a), P (0 above the diagonal). Output out; grads to q, k, v.

``world_loss``: :func:`rwref.world.losses.world_loss_forward/backward` (Eq. 20, our
reduction) on logits (B=2, T'=3, H=2, W=2, G=2, K=5) (note: class last, groups before it)
against target_indices (B, T', G, H, W) (groups *before* the grid), displacements disp and
target_disp (B, T', 2) in metres, target_valid (B, T') with one missing target, lambda_2
= 0.7:

    L = sum_g mean_{b,t,h,w} CE(logits[b,t,h,w,g], k[b,t,g,h,w])
        + lambda_2 mean_{(b,t) valid} ||disp[b,t] - target_disp[b,t]||_2
    dlogits = (softmax - onehot) / (B T' H W) per group;  ddisp = lambda_2 (disp - p) /
    (||disp - p|| n_valid), 0 at the dropped target
No ignore index in the token term. Pitfalls: mean over groups (L_tok / 2), squared
distance or per-coordinate MSE for L_L2, dividing by all B T' targets instead of the
valid ones, reading target_indices with the logits' axis order. Every distance is
>= 0.1 (away from the cone tip at 0). Intermediates: probs (like logits, the softmax of
each group), keep (B, T') as float64, distance (B, T') (the dropped one too, unused).

Note: the gradient of the key bias (attn.qkv.b[C:2C]) is exactly 0 (a softmax does not
change when a constant is added to every score of a row); the stored values are round-off
(~1e-16), compared through atol.

Float32, measured by running the same ops on float32 casts (the kernel then takes its
float32 path, with the polynomial exp): max relative error over the entries above 1 % of
the largest of their kind / max absolute error over the largest entry, and the
tolerances (rtol, atol), each passed with >= 4x headroom:
  temporal_attention_block  outputs 1.9e-6 / 7e-8, intermediates 7e-6 / 3e-7, gradients
      8e-6 / 3e-7; output.* (1e-5, 5e-7), intermediate.* (2e-5, 1e-6), grad.* (1e-5, 2e-6)
  attention_kernel_masked   outputs 1e-6 / 1e-7, intermediates 1.6e-6 / 1.4e-7, gradients
      3.6e-6 / 1.2e-7; output.* (2e-5, 5e-7), intermediate.* (1e-5, 2e-7), grad.* (1e-5, 5e-7)
  world_loss (rwref sums the loss in float64) outputs 5e-8 / 4e-8, intermediates 5e-7 /
      2.3e-7, gradients 2.6e-6 / 2e-7; * (2e-6, 1e-7), grad.* (1e-5, 1e-7)
"""

from __future__ import annotations

import numpy as np

from ..nn.attention import split_heads
from ..nn.linear import linear_forward
from ..world.block import TemporalBlock
from ..world.fast.temporal_attention_numba import (temporal_attention_backward,
                                                       temporal_attention_forward)
from ..world.losses import world_loss_backward, world_loss_forward

from .registry import case_arrays, case_group, register

__all__ = ["RERUN", "FORWARD"]

S, T, C, HEADS, FFN_MULT = 3, 5, 8, 2, 2



def _block(a: dict, dtype) -> TemporalBlock:
    block = TemporalBlock(np.random.default_rng(0), C, HEADS, FFN_MULT, kernel="numba",
                          dtype=dtype)
    for name, value in case_group(a, "param").items():
        block.params[name] = np.asarray(value, dtype)
    return block


def _block_case(a: dict, dtype=np.float64) -> dict:
    block = _block(a, dtype)
    x = np.asarray(a["input.x"], dtype)
    y, cache = block.forward(x)
    dinp, grads = block.backward(np.asarray(a["cotangent.y"], dtype), cache)
    p, ac = block.params, cache.attn
    n1, o, n2 = ac.qkv.x, ac.out.x, cache.ffn.fc1.x
    attn_out = linear_forward(o, p["attn.out.W"], p["attn.out.b"])[0]
    h = x + attn_out                                      # as TemporalBlock.forward
    qkv = linear_forward(n1, p["attn.qkv.W"], p["attn.qkv.b"])[0]
    # q, k, v per head (S, Hd, T, d), as the reference attention splits them (the
    # Numba path reads them in place from qkv)
    q, k, v = (split_heads(np.ascontiguousarray(qkv[..., i * C:(i + 1) * C]), HEADS)
               for i in range(3))
    return case_arrays(
        inputs={"x": a["input.x"]}, params=case_group(a, "param"), cotangents={"y": a["cotangent.y"]},
        intermediates=[("ln1", n1), ("qkv", qkv),
                       ("q", q), ("k", k), ("v", v), ("P", ac.attn.P),
                       ("attn_merged", o), ("attn_out", attn_out), ("h", h), ("ln2", n2),
                       ("ffn_pre", cache.ffn.act.x), ("ffn_act", cache.ffn.fc2.x),
                       ("ffn_out", y - h)],
        outputs={"y": y}, grad_inputs={"x": dinp["dx"]}, grad_params=grads)


@register("temporal_attention_block", eqs=[18], seed=181,
          float32={"output.*": (1e-5, 5e-7), "intermediate.*": (2e-5, 1e-6),
                   "grad.*": (1e-5, 2e-6)})
def temporal_attention_block_case(rng):
    """One pre-norm temporal block (LayerNorm, causal 2-head attention over T=5 frames,
    GELU FFN, residuals) on S=3 sequences of C=8 channels, all gradients."""
    block = TemporalBlock(rng, C, HEADS, FFN_MULT, kernel="numba", dtype=np.float64)
    params = {}
    for name, value in block.params.items():
        if name.endswith("gamma"):
            params[name] = rng.uniform(0.5, 1.5, value.shape)
        elif name.endswith((".b", "beta")):
            params[name] = rng.normal(0.0, 0.2, value.shape)
        else:
            params[name] = np.array(value, np.float64)
    a = {"input.x": rng.standard_normal((S, T, C)) * 1.5 + 0.3,
         "cotangent.y": rng.standard_normal((S, T, C))}
    a.update({f"param.{k}": v for k, v in params.items()})
    return _block_case(a)


def _block_forward(a: dict) -> dict:
    return {"y": _block(a, np.float64).forward(np.asarray(a["input.x"]))[0]}


def _kernel_case(a: dict, dtype=np.float64) -> dict:
    q, k, v = (np.asarray(a[f"input.{n}"], dtype) for n in "qkv")
    out, cache = temporal_attention_forward(q, k, v)
    g = temporal_attention_backward(np.asarray(a["cotangent.out"], dtype), cache)
    Tn = q.shape[2]
    return case_arrays(
        inputs=case_group(a, "input"), cotangents=case_group(a, "cotangent"),
        intermediates=[("scores", (q @ np.swapaxes(k, -1, -2)) * cache.scale),
                       ("allowed", np.tri(Tn, Tn)), ("P", cache.P)],
        outputs={"out": out}, grad_inputs={"q": g.dq, "k": g.dk, "v": g.dv})


@register("attention_kernel_masked", eqs=[18], seed=182,
          float32={"output.*": (2e-5, 5e-7), "intermediate.*": (1e-5, 2e-7),
                   "grad.*": (1e-5, 5e-7)})
def attention_kernel_masked_case(rng):
    """The Numba causal temporal-attention kernel on B=2 positions, 2 heads, T=6 frames,
    d=16, with its gradients."""
    shape = (2, 2, 6, 16)
    a = {f"input.{n}": rng.standard_normal(shape) for n in "qkv"}
    a["cotangent.out"] = rng.standard_normal(shape)
    return _kernel_case(a)


def _kernel_forward(a: dict) -> dict:
    return {"out": temporal_attention_forward(*(np.asarray(a[f"input.{n}"]) for n in "qkv"))[0]}


def _world_loss(a: dict, dtype):
    valid = np.asarray(a["input.target_valid"]) > 0.5
    return world_loss_forward(np.asarray(a["input.logits"], dtype),
                              np.asarray(a["input.disp"], dtype),
                              np.asarray(a["input.target_indices"]).astype(np.int64),
                              np.asarray(a["input.target_disp"], dtype),
                              float(a["input.lambda_ego"]), valid)


def _world_loss_case(a: dict, dtype=np.float64) -> dict:
    parts, cache = _world_loss(a, dtype)
    d = world_loss_backward(float(a["cotangent.loss"]), cache)
    logits = np.asarray(a["input.logits"], dtype)
    probs = np.stack([c.p.reshape(logits.shape[:4] + (logits.shape[-1],)) for c in cache.ce],
                     axis=4)
    dist = np.sqrt(((np.asarray(a["input.disp"], dtype)
                     - np.asarray(a["input.target_disp"], dtype)) ** 2).sum(-1))
    return case_arrays(
        inputs=case_group(a, "input"), cotangents=case_group(a, "cotangent"),
        intermediates=[("probs", probs), ("keep", cache.keep.astype(np.float64)),
                       ("distance", dist)],
        outputs={"loss": np.array(parts.total), "loss_tokens": np.array(parts.tokens),
                 "loss_ego": np.array(parts.ego), "loss_per_group": np.array(parts.per_group)},
        grad_inputs={"logits": d["dlogits"], "disp": d["ddisp"]})


@register("world_loss", eqs=[20], seed=200,
          float32={"*": (2e-6, 1e-7), "grad.*": (1e-5, 1e-7)})
def world_loss_case(rng):
    """Eq. 20 (our reduction): token cross-entropy summed over G=2 groups + 0.7 x mean ego
    displacement distance, one target dropped; gradients to logits and displacements."""
    B, Tp, H, W, G, K = 2, 3, 2, 2, 2, 5
    disp = rng.standard_normal((B, Tp, 2)) + np.array([2.5, 0.0])
    for _ in range(100):
        target_disp = disp + rng.normal(0.0, 0.5, disp.shape)
        if np.sqrt(((disp - target_disp) ** 2).sum(-1)).min() >= 0.1:
            break
    else:
        raise RuntimeError("world_loss: no targets away from the distance's cone tip found")
    valid = np.ones((B, Tp))
    valid[1, 0] = 0.0                         # no displacement into this frame (scene start)
    a = {"input.logits": rng.standard_normal((B, Tp, H, W, G, K)) * 1.5,
         "input.disp": disp,
         "input.target_indices": rng.integers(0, K, (B, Tp, G, H, W)).astype(np.float64),
         "input.target_disp": target_disp, "input.target_valid": valid,
         "input.lambda_ego": np.array(0.7), "cotangent.loss": np.array(1.0)}
    return _world_loss_case(a)


def _world_loss_forward(a: dict) -> dict:
    return {"loss": np.array(_world_loss(a, np.float64)[0].total)}


# RERUN[case](arrays, dtype): the case recomputed from its stored inputs in dtype;
# FORWARD[case](arrays): the outputs paired with the cotangents, for finite differences.
RERUN = {"temporal_attention_block": _block_case, "attention_kernel_masked": _kernel_case,
         "world_loss": _world_loss_case}
FORWARD = {"temporal_attention_block": _block_forward,
           "attention_kernel_masked": _kernel_forward, "world_loss": _world_loss_forward}
