"""The multi-scale token pyramid: spatial aggregation down, U-Net merging back up.

Paper §III-C: the scene tokens go "through spatial aggregation and downsampling" into
a hierarchy T_0 .. T_K; each scale has its own sub-world model (Eq. 18); the scales
are merged back into scale 0, where the token heads sit.

Spatial aggregation at scale 0 (a residual 3x3 convolution, per frame), so that the
per-position temporal blocks that follow see their neighbours (the ego's motion shifts
the scene across cells; predicting that needs the neighbouring cells):

    a_0 = x_0 + conv3x3_{stride 1, pad 1}(gelu(x_0))

Down (scale i-1 -> i, per frame, frames never mix; the strided convolution is the
spatial aggregation of the coarser scales):

    x_i = conv3x3_{stride 2, pad 1}(x_{i-1})      H_i = floor((H_{i-1} - 1) / 2) + 1

Up (scale i+1 -> i, a U-Net step with the skip z_i of the same scale):

    up  = crop_{H_i, W_i}(upsample_nearest_x2(u_{i+1}))
    c   = [z_i ; up]                               channel concatenation (2C)
    u_i = z_i + conv3x3_{stride 1, pad 1}(gelu(c))

Backward of the aggregation: dx_0 = da_0 + gelu^T(conv^T(da_0)).
Backward of Up (reverse order; z_i receives both the residual and the concat gradient):

    dc  = gelu^T(conv^T(du_i)),  dz_i = du_i + dc[:C],  dup = dc[C:]
    du_{i+1} = upsample^T(pad(dup))              (2x2 sum pooling of the padded map)

Shapes: features in the frames layout (B, T, H, W, C), see ``layout.py``. No
non-differentiable points.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..nn.activations import GeluCache
from ..nn.backend import resolve_ops
from ..core.checks import check_array
from ..nn.conv2d import Conv2d, Conv2dCache
from ..nn.module import Module, prefix_grads
from ..nn.upsample import (UpsampleCache, upsample_nearest2d_backward,
                               upsample_nearest2d_forward)

from .layout import crop_to, from_maps, pad_from, to_maps

__all__ = ["SpatialMix", "SpatialMixCache", "Downsample", "DownsampleCache", "UpMerge", "UpMergeCache", "scale_sizes"]


def scale_sizes(H: int, W: int, num_scales: int) -> list:
    """[(H_0, W_0), ..., (H_K, W_K)] for a stride-2, pad-1, 3x3 convolution chain."""
    sizes = [(H, W)]
    for _ in range(num_scales - 1):
        h, w = sizes[-1]
        sizes.append(((h - 1) // 2 + 1, (w - 1) // 2 + 1))
    return sizes


class SpatialMixCache(NamedTuple):
    act: GeluCache
    conv: Conv2dCache
    B: int
    T: int


class SpatialMix(Module):
    """x (B, T, H, W, C) -> x + conv3x3(gelu(x)), per frame. params: conv.W (C, C, 3, 3), conv.b."""

    def __init__(self, rng: np.random.Generator, channels: int, dtype=np.float32,
                 kernel: str = "numba"):
        super().__init__()
        self.channels = channels
        self.ops = resolve_ops(kernel)
        self.add("conv", Conv2d(rng, channels, channels, 3, stride=1, padding=1, dtype=dtype))
        self.params["conv.W"] = (self.params["conv.W"] * 0.5).astype(dtype)

    def forward(self, x):
        check_array("x", x, ("B", "T", "H", "W", self.channels))
        B, T = x.shape[:2]
        m = to_maps(x)
        a, c_act = self.ops.gelu_forward(m)
        y, c_conv = self.conv.forward(a)
        return x + from_maps(y, B, T), SpatialMixCache(c_act, c_conv, B, T)

    def backward(self, dy, cache: SpatialMixCache):
        da, g = self.conv.backward(to_maps(dy), cache.conv)
        dm = self.ops.gelu_backward(da["dx"], cache.act).dx
        return {"dx": dy + from_maps(dm, cache.B, cache.T)}, prefix_grads("conv", g)


class DownsampleCache(NamedTuple):
    conv: Conv2dCache
    B: int
    T: int


class Downsample(Module):
    """x (B, T, H, W, C) -> (B, T, H', W', C) by a 3x3 stride-2 convolution per frame.

    params: conv.W (C, C, 3, 3), conv.b (C,)
    """

    def __init__(self, rng: np.random.Generator, channels: int, dtype=np.float32):
        super().__init__()
        self.channels = channels
        self.add("conv", Conv2d(rng, channels, channels, 3, stride=2, padding=1, dtype=dtype))

    def forward(self, x):
        check_array("x", x, ("B", "T", "H", "W", self.channels))
        B, T = x.shape[:2]
        y, c = self.conv.forward(to_maps(x))
        return from_maps(y, B, T), DownsampleCache(c, B, T)

    def backward(self, dy, cache: DownsampleCache):
        dx, g = self.conv.backward(to_maps(dy), cache.conv)
        return {"dx": from_maps(dx["dx"], cache.B, cache.T)}, prefix_grads("conv", g)


class UpMergeCache(NamedTuple):
    up: UpsampleCache
    up_shape: tuple          # (B T, C, 2 H', 2 W') before the crop
    act: GeluCache
    conv: Conv2dCache
    B: int
    T: int


class UpMerge(Module):
    """(coarse u (B, T, H', W', C), skip z (B, T, H, W, C)) -> u (B, T, H, W, C).

    params: conv.W (C, 2C, 3, 3), conv.b (C,)
    """

    def __init__(self, rng: np.random.Generator, channels: int, dtype=np.float32,
                 kernel: str = "numba"):
        super().__init__()
        self.channels = channels
        self.ops = resolve_ops(kernel)
        self.add("conv", Conv2d(rng, 2 * channels, channels, 3, stride=1, padding=1, dtype=dtype))
        # A small merge branch at first: u_i starts close to the skip z_i.
        self.params["conv.W"] = (self.params["conv.W"] * 0.5).astype(dtype)

    def forward(self, coarse, skip):
        dims = check_array("skip", skip, ("B", "T", "H", "W", self.channels))
        check_array("coarse", coarse, ("B", "T", None, None, self.channels), dims)
        B, T, H, W, _ = skip.shape
        if 2 * coarse.shape[2] < H or 2 * coarse.shape[3] < W:
            raise ValueError(f"UpMerge: coarse grid {coarse.shape[2:4]} upsampled x2 does not "
                             f"cover the skip grid {(H, W)}")
        up_full, c_up = upsample_nearest2d_forward(to_maps(coarse), 2)
        z = to_maps(skip)
        cat = np.concatenate([z, crop_to(up_full, H, W)], axis=1)      # (B T, 2C, H, W)
        a, c_act = self.ops.gelu_forward(cat)
        y, c_conv = self.conv.forward(a)
        return from_maps(z + y, B, T), UpMergeCache(c_up, up_full.shape, c_act, c_conv, B, T)

    def backward(self, du, cache: UpMergeCache):
        C = self.channels
        du_m = to_maps(du)
        da, g = self.conv.backward(du_m, cache.conv)
        dcat = self.ops.gelu_backward(da["dx"], cache.act).dx
        dz = du_m + dcat[:, :C]
        dup_full = pad_from(dcat[:, C:], cache.up_shape[2], cache.up_shape[3])
        dcoarse = upsample_nearest2d_backward(dup_full, cache.up).dx
        return ({"dcoarse": from_maps(dcoarse, cache.B, cache.T),
                 "dskip": from_maps(dz, cache.B, cache.T)}, prefix_grads("conv", g))
