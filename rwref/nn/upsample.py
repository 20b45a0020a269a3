"""Nearest-neighbour upsampling by integer factors (2D maps and 3D volumes).

Forward (2D; 3D adds one more axis the same way), factors (fh, fw):

    y[b, c, h, w] = x[b, c, h // fh, w // fw]        y (B, C, fh H, fw W)

Every input pixel is copied into an fh x fw block. The map is linear, and its
adjoint adds each block back onto the pixel it came from, i.e. sum pooling
over non-overlapping fh x fw blocks:

    dx[b, c, i, j] = sum_{a < fh, e < fw} dy[b, c, fh i + a, fw j + e]

(derivation: docs/derivations/conv.md). No non-differentiable points. Shapes:
2D x (B, C, H, W) -> y (B, C, fh H, fw W); 3D x (B, C, X, Y, Z) ->
y (B, C, fx X, fy Y, fz Z). ``factor`` is an int or one int per spatial axis.
Output dtype = input dtype.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from .im2col import as_ntuple
from .module import Module

__all__ = ["upsample_nearest2d_forward", "upsample_nearest2d_backward",
           "upsample_nearest3d_forward", "upsample_nearest3d_backward",
           "UpsampleCache", "UpsampleGrads", "UpsampleNearest"]

_SPATIAL = {2: ("H", "W"), 3: ("X", "Y", "Z")}


class UpsampleCache(NamedTuple):
    x_shape: tuple     # (B, C, *S)
    factor: tuple      # one int per spatial axis


class UpsampleGrads(NamedTuple):
    dx: np.ndarray


def _forward(n: int, x: np.ndarray, factor):
    check_array("x", x, ("B", "C") + _SPATIAL[n])
    factor = as_ntuple("factor", factor, n, 1)
    B, C, spatial = x.shape[0], x.shape[1], x.shape[2:]
    # View x as (B, C, S_1, 1, S_2, 1, ...), broadcast each singleton to f_d (no
    # copy yet), then one reshape copies into (B, C, f_1 S_1, f_2 S_2, ...).
    expanded = x.reshape((B, C) + sum(((S, 1) for S in spatial), ()))
    blocks = np.broadcast_to(expanded, (B, C) + sum(((S, f) for S, f in zip(spatial, factor)), ()))
    y = blocks.reshape((B, C) + tuple(S * f for S, f in zip(spatial, factor)))
    if np.shares_memory(y, x):     # factor 1 everywhere: reshape gave a (read-only) view
        y = y.copy()
    return y, UpsampleCache(tuple(x.shape), factor)


def _backward(n: int, dy: np.ndarray, cache: UpsampleCache) -> UpsampleGrads:
    x_shape, factor = cache
    B, C, spatial = x_shape[0], x_shape[1], x_shape[2:]
    check_array("dy", dy, (B, C) + tuple(S * f for S, f in zip(spatial, factor)), finite=False)
    # Split every upsampled axis into (S_d, f_d) and sum over the f_d block axes.
    blocks = dy.reshape((B, C) + sum(((S, f) for S, f in zip(spatial, factor)), ()))
    dx = blocks.sum(axis=tuple(3 + 2 * d for d in range(n)))
    return UpsampleGrads(dx)


def upsample_nearest2d_forward(x: np.ndarray, factor=2):
    """x (B, C, H, W) -> (y (B, C, fh H, fw W), UpsampleCache)."""
    return _forward(2, x, factor)


def upsample_nearest2d_backward(dy: np.ndarray, cache: UpsampleCache) -> UpsampleGrads:
    """dy (B, C, fh H, fw W) -> UpsampleGrads(dx (B, C, H, W)): fh x fw sum pooling."""
    return _backward(2, dy, cache)


def upsample_nearest3d_forward(x: np.ndarray, factor=2):
    """x (B, C, X, Y, Z) -> (y (B, C, fx X, fy Y, fz Z), UpsampleCache)."""
    return _forward(3, x, factor)


def upsample_nearest3d_backward(dy: np.ndarray, cache: UpsampleCache) -> UpsampleGrads:
    """dy (B, C, fx X, fy Y, fz Z) -> UpsampleGrads(dx (B, C, X, Y, Z)): block sum pooling."""
    return _backward(3, dy, cache)


class UpsampleNearest(Module):
    """Parameter-free module wrapper; ``spatial_dims`` is 2 (images) or 3 (volumes)."""

    def __init__(self, factor=2, spatial_dims: int = 2):
        super().__init__()
        if spatial_dims not in _SPATIAL:
            raise ValueError(f"UpsampleNearest: spatial_dims must be 2 or 3, got {spatial_dims!r}")
        self.spatial_dims = spatial_dims
        self.factor = as_ntuple("factor", factor, spatial_dims, 1)

    def forward(self, x):
        return _forward(self.spatial_dims, x, self.factor)

    def backward(self, dy, cache):
        return {"dx": _backward(self.spatial_dims, dy, cache).dx}, {}
