"""The ego branch: the ego token's causal temporal attention, its view of the scene, d_ego.

Paper §III-C: an ego ("vehicle") token z_0 encodes the ego's motion; a vehicle decoder
d_ego turns the predicted ego token into the displacement relative to the current
frame, p^{t+1} = d_ego(z^_0^{t+1}). DESIGN.md §6: the ego token runs causal temporal
attention and aggregates the scene of its own frame. Our choice for that aggregation
(the paper does not give one): the mean over all positions of the coarsest scale's
sub-world output at the same frame, through a linear map,

    a_t  = mean_{j in scale K} z_{j,K}^t                       (B, T, C)
    g_t  = e^ego_t + tau^ego_t + a_t W_a^T + b_a               (B, T, C)
    g    = Block_L(... Block_1(g) ...)                          causal over t (Eq. 18)
    p^_{t+1} = p_t + s * (gelu(LN(g_t) W_1^T + b_1) W_2^T + b_2)     d_ego, metres

z_{j,K}^t depends on frames <= t only, so g_t (and p^_{t+1}) stays causal. d_ego
predicts the *change* from the previous displacement p_t (a constant-velocity prior):
with W_2 = 0, b_2 = 0 the branch is exactly the constant-velocity extrapolation in the
previous ego frame, and training learns the correction.

Backward, reverse order:  dg from d_ego (and dp_t += dp^_{t+1} through the residual);
the blocks in reverse; da = dg (W_a); dz_{j,K}^t = da_t / M_K for every position j.

Shapes: e_ego (B, T, C), z_coarse (B, T, H_K, W_K, C), prev_disp (B, T, 2) -> disp (B, T, 2).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..nn.activations import GeluCache, gelu_backward, gelu_forward
from ..core.checks import check_array
from ..nn.layer_norm import LayerNorm, LayerNormCache
from ..nn.linear import Linear, LinearCache
from ..nn.module import Module, init_normal, prefix_grads

from .block import TemporalBlock
from .embedding import DISP_SCALE

__all__ = ["EgoBranch", "EgoBranchCache"]


class EgoBranchCache(NamedTuple):
    agg: LinearCache
    blocks: tuple
    ln: LayerNormCache
    fc1: LinearCache
    act: GeluCache
    fc2: LinearCache
    coarse_shape: tuple        # (B, T, H_K, W_K, C)


class EgoBranch(Module):
    """params: time (T_max, C), agg.*, block0.* ..., ln.*, fc1.* (C, C), fc2.* (2, C)."""

    def __init__(self, rng: np.random.Generator, channels: int, heads: int, num_blocks: int,
                 max_frames: int, ffn_mult: int = 4, kernel: str = "numba", dtype=np.float32):
        super().__init__()
        self.channels, self.num_blocks, self.max_frames = channels, num_blocks, max_frames
        self.params["time"] = init_normal(rng, (max_frames, channels), 0.1, dtype)
        self.add("agg", Linear(rng, channels, channels, dtype=dtype))
        for i in range(num_blocks):
            self.add(f"block{i}", TemporalBlock(rng, channels, heads, ffn_mult, kernel, dtype))
        self.add("ln", LayerNorm(channels, dtype=dtype))
        self.add("fc1", Linear(rng, channels, channels, dtype=dtype))
        self.add("fc2", Linear(rng, channels, 2, dtype=dtype))
        # Start near the constant-velocity prior (a small correction, not exactly 0, so
        # every parameter gets a gradient from the first step).
        self.params["fc2.W"] = (self.params["fc2.W"] * 0.1).astype(dtype)

    def forward(self, e_ego, z_coarse, prev_disp):
        dims = check_array("e_ego", e_ego, ("B", "T", self.channels))
        check_array("z_coarse", z_coarse, ("B", "T", None, None, self.channels), dims)
        check_array("prev_disp", prev_disp, ("B", "T", 2), dims)
        T = e_ego.shape[1]
        a, c_agg = self.agg.forward(z_coarse.mean(axis=(2, 3)))
        g = e_ego + self.params["time"][:T][None] + a
        blocks = []
        for i in range(self.num_blocks):
            g, c = getattr(self, f"block{i}").forward(g)
            blocks.append(c)
        n, c_ln = self.ln.forward(g)
        h, c1 = self.fc1.forward(n)
        h, c_act = gelu_forward(h)
        delta, c2 = self.fc2.forward(h)
        disp = prev_disp.astype(delta.dtype, copy=False) + DISP_SCALE * delta
        return disp, EgoBranchCache(c_agg, tuple(blocks), c_ln, c1, c_act, c2, z_coarse.shape)

    def infer(self, e_ego, z_coarse, prev_disp, t0: int, past=None):
        """:meth:`forward` for the newest frames t0 .. t0 + Tn - 1, with one key/value
        cache per block (``past``: a list, or None at the first call). Returns
        (disp (B, Tn, 2), the updated list)."""
        dims = check_array("e_ego", e_ego, ("B", "T", self.channels))
        check_array("z_coarse", z_coarse, ("B", "T", None, None, self.channels), dims)
        check_array("prev_disp", prev_disp, ("B", "T", 2), dims)
        T = e_ego.shape[1]
        a, _ = self.agg.forward(z_coarse.mean(axis=(2, 3)))
        g = e_ego + self.params["time"][t0:t0 + T][None] + a
        past = [None] * self.num_blocks if past is None else past
        new = []
        for i, p in enumerate(past):
            g, p = getattr(self, f"block{i}").infer(g, p)
            new.append(p)
        n, _ = self.ln.forward(g)
        h, _ = self.fc1.forward(n)
        h, _ = gelu_forward(h)
        delta, _ = self.fc2.forward(h)
        return prev_disp.astype(delta.dtype, copy=False) + DISP_SCALE * delta, new

    def backward(self, ddisp, cache: EgoBranchCache):
        grads = {}
        dh, g2 = self.fc2.backward(DISP_SCALE * ddisp, cache.fc2)
        dh = gelu_backward(dh["dx"], cache.act).dx
        dn, g1 = self.fc1.backward(dh, cache.fc1)
        dg, g_ln = self.ln.backward(dn["dx"], cache.ln)
        dg = dg["dx"]
        grads.update(prefix_grads("fc2", g2))
        grads.update(prefix_grads("fc1", g1))
        grads.update(prefix_grads("ln", g_ln))
        for i in reversed(range(self.num_blocks)):
            d, g = getattr(self, f"block{i}").backward(dg, cache.blocks[i])
            dg = d["dx"]
            grads.update(prefix_grads(f"block{i}", g))
        T = dg.shape[1]
        dtime = np.zeros_like(self.params["time"])
        dtime[:T] = dg.sum(axis=0)
        grads["time"] = dtime
        dmean, g_agg = self.agg.backward(dg, cache.agg)
        grads.update(prefix_grads("agg", g_agg))
        B, T, Hk, Wk, C = cache.coarse_shape
        dz = np.broadcast_to((dmean["dx"] / (Hk * Wk))[:, :, None, None, :], cache.coarse_shape)
        return {"de_ego": dg, "dz_coarse": np.array(dz), "dprev_disp": ddisp}, grads
