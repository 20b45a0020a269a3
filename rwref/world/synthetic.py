"""A synthetic forecasting task for the world model, and a stub token decoder.

**Moving token patterns.** The ego drives forward along x at a constant speed of v
cells per frame (v drawn per window from ``speeds``), through a static world whose
token pattern is a long random strip. Seen from the ego, the scene slides towards
-x: frame t shows strip rows [v t, v t + H), so

    k_{t+1}[h, w] = k_t[h + v, w]         for h < H - v  (rows h >= H - v are new)

The ego input is the true previous displacement (v * cell_size, 0) metres, and the
d_ego target is the same (constant velocity). Copy-the-last-frame is right only where
the pattern happens not to change (everywhere when v = 0); a model that learns the
shift is right on all rows but the v new ones. The strip is half background (code 0)
and half random codes; group g > 0 carries a fixed function of group 0's code
(like the two codebooks of one cell, which describe the same place).

**LookupDecoder** is a stand-in for the tokenizer's decoder (``decoding.py``): every
latent cell becomes an f x f column of voxels whose class and height are a fixed
function of the cell's group-0 code (code 0 decodes to free space). It makes the
forecasting metrics computable on the synthetic task, and in tests.

Randomness only from the given ``np.random.Generator``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.classes import FREE

__all__ = ["SyntheticTokens", "moving_token_windows", "LookupDecoder", "copy_last_accuracy"]


@dataclass
class SyntheticTokens:
    indices: np.ndarray      # (N, T, G, H, W) int64
    prev_disp: np.ndarray    # (N, T, 2) displacement into each frame (metres)
    valid: np.ndarray        # (N, T) bool (all True here)
    codebooks: np.ndarray    # (G, K, D)
    speeds: np.ndarray       # (N,) cells per frame


def moving_token_windows(rng: np.random.Generator, num_windows: int, frames: int,
                         grid: tuple = (6, 6), groups: int = 2, codes: int = 8,
                         code_dim: int = 4, speeds: tuple = (0, 1), cell_size: float = 2.5,
                         background: float = 0.5) -> SyntheticTokens:
    """``num_windows`` windows of ``frames`` frames of a scene sliding at v cells/frame."""
    H, W = grid
    if num_windows < 1 or frames < 2 or H < 2 or W < 1 or codes < 2 or groups < 1:
        raise ValueError(f"moving_token_windows: need num_windows >= 1, frames >= 2, grid >= 2x1, "
                         f"codes >= 2, groups >= 1; got {num_windows}, {frames}, {grid}, {codes}, "
                         f"{groups}")
    vmax = max(speeds)
    codebooks = rng.standard_normal((groups, codes, code_dim))
    idx = np.zeros((num_windows, frames, groups, H, W), np.int64)
    disp = np.zeros((num_windows, frames, 2))
    v_all = rng.choice(np.asarray(speeds), size=num_windows)
    for n in range(num_windows):
        strip = rng.integers(1, codes, size=(H + vmax * frames, W))
        strip[rng.random(strip.shape) < background] = 0
        v = int(v_all[n])
        for t in range(frames):
            g0 = strip[v * t:v * t + H]
            for g in range(groups):
                # group g: a fixed permutation of the code (0 stays 0 = background)
                idx[n, t, g] = np.where(g0 == 0, 0, (g0 * (2 * g + 1) - 1) % (codes - 1) + 1)
        disp[n, :, 0] = v * cell_size
    return SyntheticTokens(idx, disp, np.ones((num_windows, frames), bool), codebooks, v_all)


def copy_last_accuracy(indices: np.ndarray) -> float:
    """Token accuracy of predicting frame t+1 as frame t, over all t, cells and groups."""
    return float((indices[:, 1:] == indices[:, :-1]).mean())


class LookupDecoder:
    """Stub decoder: (B, G, h, w) code indices -> (B, h f, w f, Z) uint8 Occ3D class grids.

    Cell code k (group 0) decodes to class ``1 + (k - 1) % 16`` filling the lowest
    ``1 + (k - 1) % Z`` voxels of its f x f column, free above; code 0 is all free.
    """

    variant = "lookup-stub"

    def __init__(self, factor: int = 2, height: int = 4):
        if factor < 1 or height < 1:
            raise ValueError(f"LookupDecoder: factor and height must be >= 1, got {factor}, {height}")
        self.factor, self.height = factor, height

    def decode_indices(self, indices: np.ndarray) -> np.ndarray:
        if not isinstance(indices, np.ndarray) or indices.ndim != 4 or indices.dtype.kind not in "iu":
            raise ValueError(f"LookupDecoder.decode_indices: expected (B, G, h, w) integer indices, "
                             f"got {getattr(indices, 'shape', type(indices).__name__)}")
        k = np.asarray(indices[:, 0], np.int64)                         # (B, h, w)
        cls = np.where(k == 0, FREE, 1 + (k - 1) % 16)
        top = np.where(k == 0, 0, 1 + (k - 1) % self.height)
        z = np.arange(self.height)
        occ = np.where(z < top[..., None], cls[..., None], FREE).astype(np.uint8)
        f = self.factor
        return np.repeat(np.repeat(occ, f, axis=1), f, axis=2)
