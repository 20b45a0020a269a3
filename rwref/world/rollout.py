"""Greedy autoregressive rollout of the world model (Eq. 17 applied repeatedly).

From H observed frames (2 s of history = 5 frames at 2 Hz) the model forecasts F
frames (3 s = 6 frames), one at a time, feeding its own outputs back:

    for k = 0 .. F-1:
        logits, disp = w(indices[0 .. H+k-1], prev_disp[0 .. H+k-1])
        indices[H+k]   = argmax_K logits[:, H+k-1]          per cell and group (greedy)
        prev_disp[H+k] = disp[:, H+k-1]                      the ego's own prediction

The model is causal, so the outputs for the old frames never change. By default
(``cached=True``) the rollout keeps every temporal attention's keys and values
(``WorldModel.infer``) and computes only the new frame at each step: H + F - 1 frame
passes instead of H + (H + 1) + ... + (H + F - 1). ``cached=False`` recomputes the
whole prefix with the training forward at every step; it is the reference the
cached rollout is tested against.

argmax is piecewise constant (no gradient flows through a rollout; it is inference
only); ties go to the lowest code index (``np.argmax``).

Shapes: indices (B, H, G, h, w) int, prev_disp (B, H, 2), command (B, H + F - 1) int
or None -> RolloutResult(indices (B, F, G, h, w), disp (B, F, 2)); ``disp[:, k]`` is the
predicted displacement from frame H-1+k to H+k, in the ego frame of H-1+k.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array, check_shape

__all__ = ["RolloutResult", "rollout"]


class RolloutResult(NamedTuple):
    indices: np.ndarray        # (B, F, G, h, w) predicted code indices, int64
    disp: np.ndarray           # (B, F, 2) predicted step displacements (metres)
    probs_max: np.ndarray      # (B, F, h, w, G) the winning softmax probability


def rollout(model, indices, prev_disp, steps: int, command=None,
            cached: bool = True) -> RolloutResult:
    """Forecast ``steps`` frames after the H given ones (greedy, ego fed back)."""
    if not isinstance(indices, np.ndarray) or indices.ndim != 5:
        raise ValueError(f"indices: expected (B, H, G, h, w) code indices, got "
                         f"{getattr(indices, 'shape', type(indices).__name__)}")
    B, H = indices.shape[:2]
    check_array("prev_disp", prev_disp, (B, H, 2))
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if H + steps - 1 > model.spec.max_frames:
        raise ValueError(f"rollout: {H} history frames + {steps} steps needs {H + steps - 1} input "
                         f"frames, but the model was built for max_frames={model.spec.max_frames}")
    if command is not None:
        check_shape("command", command, (B, H + steps - 1))
    idx = np.asarray(indices, dtype=np.int64)
    disp_in = np.asarray(prev_disp, dtype=np.float64)
    out_idx, out_disp, out_p = [], [], []
    dtype = model.params["head.W"].dtype
    state = None
    for k in range(steps):
        T = H + k
        if cached:      # the new frames only: all H at the first step, then the last one
            new = slice(0, T) if state is None else slice(T - 1, T)
            out, state = model.infer(idx[:, new], disp_in[:, new].astype(dtype),
                                     None if command is None else command[:, new], state)
        else:
            out, _ = model.forward(idx, disp_in.astype(dtype),
                                   None if command is None else command[:, :T])
        logits = np.asarray(out["logits"][:, -1], dtype=np.float64)      # (B, h, w, G, K)
        nxt = logits.argmax(axis=-1)                                     # (B, h, w, G)
        z = logits - logits.max(axis=-1, keepdims=True)
        pmax = 1.0 / np.exp(z).sum(axis=-1)                              # softmax at the argmax
        d = np.asarray(out["disp"][:, -1], dtype=np.float64)             # (B, 2)
        nxt = nxt.transpose(0, 3, 1, 2)                                  # (B, G, h, w)
        out_idx.append(nxt)
        out_disp.append(d)
        out_p.append(pmax)
        idx = np.concatenate([idx, nxt[:, None]], axis=1)
        disp_in = np.concatenate([disp_in, d[:, None]], axis=1)
    return RolloutResult(np.stack(out_idx, 1), np.stack(out_disp, 1), np.stack(out_p, 1))
