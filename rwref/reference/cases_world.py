"""Reference case of the world model (Eq. 17, 18, 20), float64.

``world_smoke``: a smoke-sized model (latent 4 x 4, G = 2 codebooks of K = 5 codes of
D = 3, C = 8 channels, 2 heads, 1 block per scale, 2 scales, FFN hidden 2C, max 4 input
frames) on B = 2 windows of T = 5 frames:

* one teacher-forced step: inputs (frames 0..3), the intermediates per scale (see
  ``WorldModel.forward(record=...)``), the attention weights of every block, outputs
  (token logits, displacements), the Eq. 20 loss (lambda_2 = 1, our reduction: sum over
  groups of the mean CE + mean Euclidean distance) and dL/d(every parameter) and
  dL/d(prev_disp) for the cotangent dL = 1;
* a two-step greedy rollout from frames 0..1 (the predicted code indices as float64
  and the predicted displacements);
* ``trajectory.loss``: the loss before each of 3 optimiser steps (global-norm clip to 1,
  AdamW lr 1e-2, betas (0.9, 0.999), eps 1e-8, weight decay 0.01 on ``*.W`` only).

Parameter names are the model's (``input.param.<name>``); indices are stored as float64
(exact small integers). The code vector of a cell is concat_g codebooks[g, k_g] divided
by the codebooks' RMS (``embedding.py``).
"""

from __future__ import annotations

import numpy as np

from rwref.nn.optim import AdamW, clip_grad_norm
from rwref.world.loss import teacher_forcing, world_loss_backward, world_loss_forward
from rwref.world.model import WorldModel, WorldModelSpec
from rwref.world.rollout import rollout

from .registry import register

SPEC = WorldModelSpec(dim=8, heads=2, blocks_per_scale=1, num_scales=2, ffn_mult=2, max_frames=4)
G, K, D, B, T, H, W = 2, 5, 3, 2, 5, 4, 4


def _step(model, indices, prev_disp):
    inp, tgt = teacher_forcing(indices, prev_disp)
    record = {}
    out, cache = model.forward(inp["indices"], inp["prev_disp"], record=record)
    parts, lc = world_loss_forward(out["logits"], out["disp"], tgt["indices"], tgt["disp"], 1.0)
    d = world_loss_backward(1.0, lc)
    dinp, grads = model.backward({"logits": d["dlogits"], "disp": d["ddisp"]}, cache)
    return inp, out, parts, record, cache, dinp, grads


@register("world_smoke", eqs=[17, 18, 20], seed=170,
          description="world model smoke: teacher-forced step, grads, 2-step rollout, 3 AdamW steps")
def world_smoke_case(rng: np.random.Generator) -> dict:
    codebooks = rng.standard_normal((G, K, D))
    model = WorldModel(rng, codebooks, SPEC, dtype=np.float64)
    indices = rng.integers(0, K, (B, T, G, H, W))
    prev_disp = rng.standard_normal((B, T, 2)) + np.array([2.5, 0.0])
    out_arrays = {"input.codebooks": codebooks, "input.indices": indices.astype(np.float64),
                  "input.prev_disp": prev_disp, "cotangent.loss": np.array(1.0)}
    out_arrays.update({f"input.param.{k}": np.array(v) for k, v in model.params.items()})

    inp, out, parts, record, cache, dinp, grads = _step(model, indices, prev_disp)
    for k, v in record.items():
        out_arrays[f"intermediate.{k}"] = v
    for i, sub in enumerate(cache.sub):
        for j, blk in enumerate(sub.blocks):
            out_arrays[f"intermediate.attention_P.scale{i}.block{j}"] = blk.attn.attn.P
    for j, blk in enumerate(cache.ego.blocks):
        out_arrays[f"intermediate.attention_P.ego.block{j}"] = blk.attn.attn.P
    out_arrays.update({"output.logits": out["logits"], "output.disp": out["disp"],
                       "output.loss": np.array(parts.total), "output.loss_tokens": np.array(parts.tokens),
                       "output.loss_ego": np.array(parts.ego),
                       "grad.prev_disp_inputs": dinp["dprev_disp"]})   # d/d prev_disp[:, :T-1]
    out_arrays.update({f"grad.param.{k}": v for k, v in grads.items()})

    r = rollout(model, indices[:, :2], prev_disp[:, :2], steps=2)
    out_arrays["output.rollout_indices"] = r.indices.astype(np.float64)
    out_arrays["output.rollout_disp"] = r.disp

    opt = AdamW(model.params, lr=1e-2, weight_decay=0.01, decay=lambda n: n.endswith(".W"))
    losses = []
    for _ in range(3):
        _, _, parts, _, _, _, grads = _step(model, indices, prev_disp)
        losses.append(parts.total)
        clip_grad_norm(grads, 1.0)
        opt.step(grads)
    out_arrays["trajectory.loss"] = np.array(losses)
    return out_arrays
