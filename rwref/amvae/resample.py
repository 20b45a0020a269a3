"""Changing resolution inside the tokenizer: stride-2 conv down, nearest x2 + conv up.

Down (encoder): a 3 x 3 convolution with stride 2 and padding 1,

    y = conv_s2(x)      (B, C, H, W) -> (B, C, ceil(H / 2), ceil(W / 2))

(OccWorld pads asymmetrically and gets floor(H / 2); padding 1 keeps every input
row for odd sizes, which the 13 x 13 latent of the Table 4 study needs.)

Up (decoder): nearest-neighbour x2, a crop back to the encoder's size at that level
(only odd sizes lose their last row / column), then a 3 x 3 conv with padding 1:

    u = upsample_nearest(x, 2)[:, :, :H_t, :W_t]        (B, C, H_t, W_t), H_t <= 2 H
    y = conv(u)

Backward of the crop: zero-pad dy back to (2H, 2W) (the cropped entries did not
reach the output); then the nearest upsample's adjoint sums each 2 x 2 block.
All three maps are linear: no non-differentiable points.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from ..nn.conv2d import Conv2d
from ..nn.module import Module, prefix_grads
from ..nn.upsample import upsample_nearest2d_backward, upsample_nearest2d_forward

__all__ = ["Downsample", "Upsample", "UpsampleCache", "crop_forward", "crop_backward",
           "level_sizes"]


def level_sizes(hw: tuple, n_down: int) -> list:
    """Spatial sizes [(H, W), (ceil(H/2), ceil(W/2)), ...] of the n_down + 1 levels."""
    sizes = [tuple(int(s) for s in hw)]
    for _ in range(n_down):
        sizes.append(tuple((s + 1) // 2 for s in sizes[-1]))
    return sizes


def crop_forward(x: np.ndarray, hw: tuple) -> np.ndarray:
    """x (B, C, H, W) -> x[:, :, :h, :w] for hw = (h, w) <= (H, W)."""
    h, w = hw
    if h > x.shape[2] or w > x.shape[3]:
        raise ValueError(f"crop: target size {hw} is larger than the input's {x.shape[2:]}")
    return np.ascontiguousarray(x[:, :, :h, :w])


def crop_backward(dy: np.ndarray, full_hw: tuple) -> np.ndarray:
    """The adjoint of the crop: dy (B, C, h, w) zero-padded to (B, C, *full_hw)."""
    dx = np.zeros(dy.shape[:2] + tuple(full_hw), dtype=dy.dtype)
    dx[:, :, :dy.shape[2], :dy.shape[3]] = dy
    return dx


class Downsample(Module):
    """params: conv.{W, b} (C -> C, 3 x 3, stride 2, padding 1)."""

    def __init__(self, rng: np.random.Generator, channels: int, dtype=np.float32):
        super().__init__()
        self.add("conv", Conv2d(rng, channels, channels, 3, stride=2, padding=1, dtype=dtype))

    def forward(self, x):
        """x (B, C, H, W) -> (B, C, ceil(H/2), ceil(W/2))."""
        return self.conv.forward(x)

    def backward(self, dy, cache):
        d, g = self.conv.backward(dy, cache)
        return d, prefix_grads("conv", g)


class UpsampleCache(NamedTuple):
    up: tuple          # nearest-upsample cache
    full_hw: tuple     # (2H, 2W) before the crop
    conv: tuple


class Upsample(Module):
    """params: conv.{W, b} (C -> C, 3 x 3, padding 1)."""

    def __init__(self, rng: np.random.Generator, channels: int, dtype=np.float32):
        super().__init__()
        self.channels = channels
        self.add("conv", Conv2d(rng, channels, channels, 3, padding=1, dtype=dtype))

    def forward(self, x, out_hw: tuple):
        """x (B, C, H, W) -> (B, C, *out_hw) with out_hw <= (2H, 2W)."""
        check_array("x", x, (None, self.channels, None, None))
        u, c_up = upsample_nearest2d_forward(x, 2)
        full_hw = u.shape[2:]
        u = crop_forward(u, out_hw)
        y, c_conv = self.conv.forward(u)
        return y, UpsampleCache(c_up, tuple(full_hw), c_conv)

    def backward(self, dy, cache: UpsampleCache):
        d, g = self.conv.backward(dy, cache.conv)
        du = crop_backward(d["dx"], cache.full_hw)
        dx = upsample_nearest2d_backward(du, cache.up).dx
        return {"dx": dx}, prefix_grads("conv", g)
