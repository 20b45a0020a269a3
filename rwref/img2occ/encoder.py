"""The image encoder: a small CNN, trained from scratch, shared by the six cameras.

The paper extracts 2D features with a pretrained BEVStereo4D backbone and a Swin
Transformer. No pretrained weights are available here and the budget is two CPU
cores, so rwref uses this small two-scale CNN instead (docs/paper-notes.md).

Architecture (x (V, 5, H, W): RGB plus two pixel-coordinate channels, see
``geometry.image_tensor``; w = feat_channels, ConvNormAct = conv -> GN -> SiLU):

    s  = ConvNormAct(5 -> w,    3x3, stride 2)(x)          H/2
    d  = ConvNormAct(w -> 2w,   3x3, stride 2)(s)          H/4
    m  = d + ConvNormAct(2w -> 2w, 3x3)(d)                 H/4   (residual)
    c  = ConvNormAct(2w -> 2w, 3x3)(ConvNormAct(2w -> 2w, 3x3, stride 2)(m))   H/8
    u  = crop(upsample_nearest_x2(c))                      H/4   (crop: ceil sizes)
    f  = Conv1x1(2w -> w + D)(m + u)                       (V, w + D, H/4, W/4)

The first w output channels are the context features, the last D the logits of
the per-pixel depth distribution used by the lifting (``lifting.py``).

The coarse branch doubles the receptive field cheaply. Backward: the reverse
chain, with the crop's adjoint a zero pad and the residual/skip sums copying
their cotangent to both branches. H and W must be multiples of ``STRIDE`` = 4.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from ..nn.conv2d import Conv2d
from ..nn.module import Module, prefix_grads
from ..nn.upsample import upsample_nearest2d_backward, upsample_nearest2d_forward
from .blocks import ConvNormAct, conv_module_backward

__all__ = ["ImageEncoder", "EncoderCache", "STRIDE", "IN_CHANNELS"]

STRIDE = 4          # image pixels per feature-map pixel
IN_CHANNELS = 5     # RGB + (u, v) coordinates


class EncoderCache(NamedTuple):
    stem: tuple
    down: tuple
    mid: tuple
    coarse1: tuple
    coarse2: tuple
    up: tuple
    out: tuple
    hw4: tuple        # (H/4, W/4)


class ImageEncoder(Module):
    """params under stem., down., mid., coarse1., coarse2., out. (see module docstring)."""

    def __init__(self, rng: np.random.Generator, feat_channels: int, depth_bins: int = 0,
                 dtype=np.float32):
        super().__init__()
        w = int(feat_channels)
        self.feat_channels, self.out_channels = w, w + int(depth_bins)
        self.add("stem", ConvNormAct(rng, 2, IN_CHANNELS, w, 3, 2, 1, dtype))
        self.add("down", ConvNormAct(rng, 2, w, 2 * w, 3, 2, 1, dtype))
        self.add("mid", ConvNormAct(rng, 2, 2 * w, 2 * w, 3, 1, 1, dtype))
        self.add("coarse1", ConvNormAct(rng, 2, 2 * w, 2 * w, 3, 2, 1, dtype))
        self.add("coarse2", ConvNormAct(rng, 2, 2 * w, 2 * w, 3, 1, 1, dtype))
        self.add("out", Conv2d(rng, 2 * w, self.out_channels, 1, dtype=dtype))

    def forward(self, x):
        """x (V, 5, H, W) -> (features (V, w + D, H/4, W/4), EncoderCache)."""
        check_array("images", x, ("V", IN_CHANNELS, "H", "W"))
        H, W = x.shape[2:]
        if H % STRIDE or W % STRIDE:
            raise ValueError(f"images: height {H} and width {W} must be multiples of {STRIDE} "
                             f"(the encoder's stride)")
        h4, w4 = H // STRIDE, W // STRIDE
        s, c_stem = self.stem.forward(x)
        d, c_down = self.down.forward(s)
        r, c_mid = self.mid.forward(d)
        m = d + r
        c1, c_c1 = self.coarse1.forward(m)
        c2, c_c2 = self.coarse2.forward(c1)
        up, c_up = upsample_nearest2d_forward(c2, 2)
        f, c_out = self.out.forward(m + up[:, :, :h4, :w4])
        return f, EncoderCache(c_stem, c_down, c_mid, c_c1, c_c2, c_up, c_out, (h4, w4))

    def backward(self, dfeatures, cache: EncoderCache, need_dx: bool = True):
        """dfeatures (V, w + D, H/4, W/4) -> ({"dx": (V, 5, H, W) or None}, grads).

        ``need_dx=False`` (the model: images are data) skips the input gradient."""
        grads = {}
        d_out, g = conv_module_backward(self.out, dfeatures, cache.out)
        grads.update(prefix_grads("out", g))
        dsum = d_out["dx"]                                   # d(m + u)
        h4, w4 = cache.hw4
        V, C = dsum.shape[:2]
        hu, wu = cache.up.x_shape[2] * 2, cache.up.x_shape[3] * 2
        dup = np.zeros((V, C, hu, wu), dsum.dtype)           # adjoint of the crop: zero pad
        dup[:, :, :h4, :w4] = dsum
        dc2 = upsample_nearest2d_backward(dup, cache.up).dx
        d, g = self.coarse2.backward(dc2, cache.coarse2)
        grads.update(prefix_grads("coarse2", g))
        d, g = self.coarse1.backward(d["dx"], cache.coarse1)
        grads.update(prefix_grads("coarse1", g))
        dm = dsum + d["dx"]
        d, g = self.mid.backward(dm, cache.mid)
        grads.update(prefix_grads("mid", g))
        dd = dm + d["dx"]                                    # residual: m = d + mid(d)
        d, g = self.down.backward(dd, cache.down)
        grads.update(prefix_grads("down", g))
        d, g = self.stem.backward(d["dx"], cache.stem, need_dx)
        grads.update(prefix_grads("stem", g))
        return {"dx": d["dx"]}, grads
