"""The three memory layouts of world-model features and the moves between them.

A scale's features are one C-vector per (sample b, frame t, cell h, w). Each op wants
them arranged differently, so the model moves them between three layouts:

    frames     (B, T, H, W, C)   the canonical layout (linears act on the last axis)
    sequences  (B H W, T, C)     one time series per position: temporal attention (Eq. 18)
    maps       (B T, C, H, W)    one image per frame: the strided convolutions

Every move is a permutation of entries, so its backward is the inverse permutation
(the transpose of a permutation matrix is its inverse): ``to_sequences`` and
``from_sequences`` are each other's adjoint, and so are ``to_maps`` / ``from_maps``.

``crop_to`` keeps the top-left (H, W) corner of a map (after a x2 upsampling of an
odd-sized grid: 25 -> 13 -> 26 -> crop to 25); its adjoint ``pad_from`` puts zeros
back where the cropped-off entries were.
"""

from __future__ import annotations

import numpy as np

__all__ = ["to_sequences", "from_sequences", "to_maps", "from_maps", "crop_to", "pad_from"]


def to_sequences(x: np.ndarray) -> np.ndarray:
    """(B, T, H, W, C) -> (B H W, T, C); row s = (b H + h) W + w."""
    B, T, H, W, C = x.shape
    return np.ascontiguousarray(x.transpose(0, 2, 3, 1, 4)).reshape(B * H * W, T, C)


def from_sequences(s: np.ndarray, B: int, H: int, W: int) -> np.ndarray:
    """(B H W, T, C) -> (B, T, H, W, C); the inverse (and adjoint) of :func:`to_sequences`."""
    _, T, C = s.shape
    return np.ascontiguousarray(s.reshape(B, H, W, T, C).transpose(0, 3, 1, 2, 4))


def to_maps(x: np.ndarray) -> np.ndarray:
    """(B, T, H, W, C) -> (B T, C, H, W); image n = b T + t."""
    B, T, H, W, C = x.shape
    return np.ascontiguousarray(x.transpose(0, 1, 4, 2, 3)).reshape(B * T, C, H, W)


def from_maps(m: np.ndarray, B: int, T: int) -> np.ndarray:
    """(B T, C, H, W) -> (B, T, H, W, C); the inverse (and adjoint) of :func:`to_maps`."""
    _, C, H, W = m.shape
    return np.ascontiguousarray(m.reshape(B, T, C, H, W).transpose(0, 1, 3, 4, 2))


def crop_to(m: np.ndarray, H: int, W: int) -> np.ndarray:
    """(N, C, H', W') -> (N, C, H, W), the top-left corner (H <= H', W <= W')."""
    if m.shape[2] < H or m.shape[3] < W:
        raise ValueError(f"crop_to: map of shape {m.shape} is smaller than the target {H}x{W}")
    return np.ascontiguousarray(m[:, :, :H, :W])


def pad_from(dm: np.ndarray, H_full: int, W_full: int) -> np.ndarray:
    """Adjoint of :func:`crop_to`: (N, C, H, W) -> (N, C, H_full, W_full), zeros elsewhere."""
    N, C, H, W = dm.shape
    out = np.zeros((N, C, H_full, W_full), dtype=dm.dtype)
    out[:, :, :H, :W] = dm
    return out
