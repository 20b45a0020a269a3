"""Conv -> GroupNorm -> SiLU, the one building block of Img2Occ's 2D and 3D networks.

Forward (2D or 3D; x (B, C_in, *S)):

    a = conv(x; W)            no bias: GroupNorm's beta takes its place
    n = GN(a; gamma, beta)    G groups (``norm_groups``)
    y = silu(n) = n sigmoid(n)

Backward, in reverse: dn = silu'(n) dy, (da, dgamma, dbeta) = GN^T(dn),
(dx, dW) = conv^T(da). Each step is the op's own backward in ``rwref.nn``; the
convolution's can skip dx when the input needs no gradient (the images).
Smooth everywhere (no non-differentiable points).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..nn.activations import silu_backward, silu_forward
from ..nn.conv2d import Conv2d, conv2d_backward
from ..nn.conv3d import Conv3d, conv3d_backward
from ..nn.group_norm import GroupNorm
from ..nn.module import Module, prefix_grads

__all__ = ["norm_groups", "ConvNormAct", "ConvNormActCache", "conv_backward",
           "conv_module_backward"]


def conv_backward(dy: np.ndarray, cache, need_dx: bool = True):
    """(dx or None, dW, db or None) of a Conv2dCache / Conv3dCache: ``rwref.nn``'s own
    conv2d / conv3d backward, with the input gradient skipped when ``need_dx`` is False.

    dy (B, C_out, *out) -> dx (B, C, *S), dW like W, db (C_out,).
    """
    backward = conv2d_backward if len(cache.x_shape) == 4 else conv3d_backward
    g = backward(dy, cache, need_dx)
    return g.dx, g.dW, g.db


def conv_module_backward(module, dy, cache, need_dx: bool = True):
    """``Conv2d`` / ``Conv3d`` module backward, optionally without the input gradient."""
    return module.backward(dy, cache, need_dx)


def norm_groups(channels: int) -> int:
    """GroupNorm groups: the largest of 8, 4, 2 leaving >= 2 channels per group, else 1."""
    for g in (8, 4, 2):
        if channels % g == 0 and channels // g >= 2:
            return g
    return 1


class ConvNormActCache(NamedTuple):
    conv: tuple
    norm: tuple
    act: tuple


class ConvNormAct(Module):
    """params: conv.W (C_out, C_in, k..), norm.gamma (C_out,), norm.beta (C_out,).

    ``dims`` is 2 (images, x (B, C, H, W)) or 3 (volumes, x (B, C, X, Y, Z)).
    """

    def __init__(self, rng: np.random.Generator, dims: int, c_in: int, c_out: int,
                 kernel_size: int = 3, stride: int = 1, padding: int = 1, dtype=np.float32):
        super().__init__()
        if dims not in (2, 3):
            raise ValueError(f"ConvNormAct: dims must be 2 or 3, got {dims!r}")
        conv_cls = Conv2d if dims == 2 else Conv3d
        self.add("conv", conv_cls(rng, c_in, c_out, kernel_size, stride, padding, bias=False,
                                  dtype=dtype))
        self.add("norm", GroupNorm(norm_groups(c_out), c_out, dtype=dtype))

    def forward(self, x):
        a, c_conv = self.conv.forward(x)
        n, c_norm = self.norm.forward(a)
        y, c_act = silu_forward(n)
        return y, ConvNormActCache(c_conv, c_norm, c_act)

    def backward(self, dy, cache: ConvNormActCache, need_dx: bool = True):
        """-> ({"dx": dx or None}, grads). ``need_dx=False`` skips the input gradient."""
        dn = silu_backward(dy, cache.act).dx
        d_norm, g_norm = self.norm.backward(dn, cache.norm)
        d_conv, g_conv = conv_module_backward(self.conv, d_norm["dx"], cache.conv, need_dx)
        grads = {**prefix_grads("conv", g_conv), **prefix_grads("norm", g_norm)}
        return {"dx": d_conv["dx"]}, grads
