"""Inputs of the world model (Eq. 17): scene tokens from the frozen codebooks, the ego input.

**Scene tokens.** The frozen tokenizer gives every latent cell (h, w) of frame t
G code indices k_{t,g,h,w} into its codebooks C_g (G, K, D) (DESIGN.md §5: G = 2,
C_Air and C_N-Air). A cell is the concatenation of its G code vectors, brought to
unit scale by the codebooks' root-mean-square rho (a constant, so a tokenizer with
large codes does not change the model's operating point):

    e_{t,h,w} = [C_1[k_{t,1,h,w}] ; ... ; C_G[k_{t,G,h,w}]] / rho      (G D)
    x_{t,h,w} = e_{t,h,w} W^T + b + tau_t                              (C)

with tau (T_max, C) a learned temporal embedding (frame index within the window).
The codebooks are frozen (stage 2 of the paper's training), so only W, b and tau
get gradients:

    dW = sum dx^T e,   db = sum dx,   dtau_t = sum_{b,h,w} dx_{b,t,h,w}

**Ego input.** The ego token of frame t is built from the previous displacement
p_t = (dx, dy) (how the ego moved into frame t, in the ego frame of t-1; metres)
and an optional driving command one-hot c_t (n_cmd classes):

    u_t = [p_t / s ; onehot(c_t)],     e^ego_t = u_t W_e^T + b_e         (C)

s = DISP_SCALE metres keeps u at O(1). d e^ego / d p_t = W_e[:, :2] / s, so the
model's gradient reaches the displacement inputs (they are differentiable inputs
of the whole model; the indices and the command are not).

Shapes: indices (B, T, G, H, W) int, codebooks (G, K, D) -> x (B, T, H, W, C);
prev_disp (B, T, 2), command (B, T) int or None -> e^ego (B, T, C).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array, check_shape
from ..nn.embedding import check_indices
from ..nn.linear import Linear, LinearCache
from ..nn.module import Module, init_normal, prefix_grads

__all__ = ["DISP_SCALE", "TokenEmbedding", "TokenEmbeddingCache", "EgoInput", "EgoInputCache",
           "lookup_codes", "check_codebooks"]

DISP_SCALE = 2.5   # metres; a 5 m/s ego moves 2.5 m per 0.5 s keyframe step


def check_codebooks(codebooks) -> None:
    check_array("codebooks", codebooks, ("G", "K", "D"))
    if min(codebooks.shape) < 1:
        raise ValueError(f"codebooks: every axis of (G, K, D) must be >= 1, got {codebooks.shape}")


def lookup_codes(indices: np.ndarray, codebooks: np.ndarray) -> np.ndarray:
    """(B, T, G, H, W) indices, (G, K, D) codebooks -> (B, T, H, W, G D) concatenated codes."""
    G, K, D = codebooks.shape
    check_shape("indices", indices, (None, None, G, None, None))
    check_indices("indices", indices, K)
    B, T, _, H, W = indices.shape
    out = np.empty((B, T, H, W, G, D), dtype=codebooks.dtype)
    for g in range(G):
        out[..., g, :] = codebooks[g][indices[:, :, g]]
    return out.reshape(B, T, H, W, G * D)


class TokenEmbeddingCache(NamedTuple):
    proj: LinearCache
    T: int


class TokenEmbedding(Module):
    """params: proj.W (C, G D), proj.b (C,), time (T_max, C). Codebooks are frozen (not params)."""

    def __init__(self, rng: np.random.Generator, codebooks: np.ndarray, channels: int,
                 max_frames: int, dtype=np.float32):
        super().__init__()
        check_codebooks(codebooks)
        G, K, D = codebooks.shape
        self.codebooks = np.array(codebooks, dtype=np.float64)           # frozen
        rms = float(np.sqrt(np.mean(self.codebooks ** 2)))
        self.code_rms = rms if rms > 0 else 1.0
        self.channels, self.max_frames = channels, max_frames
        self.add("proj", Linear(rng, G * D, channels, dtype=dtype))
        self.params["time"] = init_normal(rng, (max_frames, channels), 0.1, dtype)

    def forward(self, indices, t0: int = 0):
        """indices (B, T, G, H, W) int -> (x (B, T, H, W, C), cache).

        ``t0``: the frame index of the first given frame (a cached rollout embeds only
        its newest frame); frame t gets the temporal embedding time[t]."""
        if not isinstance(indices, np.ndarray) or indices.ndim != 5:
            raise ValueError(f"indices: expected (B, T, G, H, W) integer code indices, got "
                             f"{getattr(indices, 'shape', type(indices).__name__)}")
        T = indices.shape[1]
        if not 1 <= T or t0 < 0 or t0 + T > self.max_frames:
            raise ValueError(f"indices: frames {t0}..{t0 + T - 1}, the model handles frames "
                             f"0..{self.max_frames - 1}")
        dtype = self.params["proj.W"].dtype
        e = lookup_codes(indices, (self.codebooks / self.code_rms).astype(dtype))
        x, c = self.proj.forward(e)
        x = x + self.params["time"][t0:t0 + T][None, :, None, None, :]
        return x, TokenEmbeddingCache(c, T)

    def backward(self, dx, cache: TokenEmbeddingCache):
        _, g = self.proj.backward(dx, cache.proj)
        dtime = np.zeros_like(self.params["time"])
        dtime[:cache.T] = dx.sum(axis=(0, 2, 3))
        return {}, {**prefix_grads("proj", g), "time": dtime}


class EgoInputCache(NamedTuple):
    proj: LinearCache


class EgoInput(Module):
    """params: proj.W (C, 2 + n_cmd), proj.b (C,). prev_disp (B, T, 2) [, command (B, T)] -> (B, T, C)."""

    def __init__(self, rng: np.random.Generator, channels: int, num_commands: int = 0,
                 dtype=np.float32):
        super().__init__()
        if num_commands < 0:
            raise ValueError(f"EgoInput: num_commands must be >= 0, got {num_commands}")
        self.channels, self.num_commands = channels, num_commands
        self.add("proj", Linear(rng, 2 + num_commands, channels, dtype=dtype))

    def features(self, prev_disp, command=None) -> np.ndarray:
        """u = [p / s ; onehot(c)] (B, T, 2 + n_cmd)."""
        check_array("prev_disp", prev_disp, ("B", "T", 2))
        B, T, _ = prev_disp.shape
        u = prev_disp / DISP_SCALE
        if self.num_commands:
            if command is None:
                raise ValueError(f"command: this model takes a command one-hot of "
                                 f"{self.num_commands} classes; got None")
            check_shape("command", command, (B, T))
            check_indices("command", command, self.num_commands)
            u = np.concatenate([u, np.eye(self.num_commands, dtype=u.dtype)[command]], axis=-1)
        elif command is not None:
            raise ValueError("command: this model was built with num_commands=0 and takes none")
        return u.astype(self.params["proj.W"].dtype, copy=False)

    def forward(self, prev_disp, command=None):
        e, c = self.proj.forward(self.features(prev_disp, command))
        return e, EgoInputCache(c)

    def backward(self, de, cache: EgoInputCache):
        du, g = self.proj.backward(de, cache.proj)
        return {"dprev_disp": du["dx"][..., :2] / DISP_SCALE}, prefix_grads("proj", g)
