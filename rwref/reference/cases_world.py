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

Parameter names are the model's (``param.<name>``); indices are stored as float64
(exact small integers). The code vector of a cell is concat_g codebooks[g, k_g] divided
by the codebooks' RMS (``embedding.py``).
"""

from __future__ import annotations

import numpy as np

from ..nn.optim import AdamW, clip_grad_norm, decays_weight
from ..world.losses import teacher_forcing, world_loss_backward, world_loss_forward
from ..world.model import WorldModel, WorldModelSpec
from ..world.rollout import rollout

from .registry import case_arrays, register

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
    inp, out, parts, record, cache, dinp, grads = _step(model, indices, prev_disp)
    S = SPEC.num_scales
    # forward order: embedding, ego input, the scales going down, each scale's temporal
    # blocks and output, the way up, then the ego head's own temporal block
    inter = [("embed", record["embed"]), ("e_ego", record["e_ego"])]
    inter += [(f"x{i}", record[f"x{i}"]) for i in range(S)]
    for i, sub in enumerate(cache.sub):
        inter += [(f"attention_P.scale{i}.block{j}", blk.attn.attn.P)
                  for j, blk in enumerate(sub.blocks)]
        inter.append((f"z{i}", record[f"z{i}"]))
    inter += [(f"u{i}", record[f"u{i}"]) for i in reversed(range(S - 1))]
    inter += [(f"attention_P.ego.block{j}", blk.attn.attn.P)
              for j, blk in enumerate(cache.ego.blocks)]

    r = rollout(model, indices[:, :2], prev_disp[:, :2], steps=2)
    params0 = {k: np.array(v) for k, v in model.params.items()}

    opt = AdamW(model.params, lr=1e-2, weight_decay=0.01, decay=decays_weight)
    losses = []
    for _ in range(3):
        _, _, step_parts, _, _, _, step_grads = _step(model, indices, prev_disp)
        losses.append(step_parts.total)
        clip_grad_norm(step_grads, 1.0)
        opt.step(step_grads)
    return case_arrays(
        # prev_disp_inputs = prev_disp[:, :T-1], what the teacher-forced step reads; the
        # rest of prev_disp is the target of the ego loss
        inputs={"codebooks": codebooks, "indices": indices.astype(np.float64),
                "prev_disp": prev_disp, "prev_disp_inputs": inp["prev_disp"]},
        params=params0, cotangents={"loss": np.array(1.0)}, intermediates=inter,
        outputs={"logits": out["logits"], "disp": out["disp"], "loss": np.array(parts.total),
                 "loss_tokens": np.array(parts.tokens), "loss_ego": np.array(parts.ego),
                 "rollout_indices": r.indices.astype(np.float64), "rollout_disp": r.disp},
        grad_inputs={"prev_disp_inputs": dinp["dprev_disp"]},
        grad_params=grads, trajectory={"loss": np.array(losses)})
