"""The residual block of the OccWorld-style 2D encoder and decoder (Eq. 8 and Eq. 10 trunks).

Forward (x (B, C_in, H, W) -> y (B, C_out, H, W)), with GN = GroupNorm, swish = x sigmoid(x)
and both convolutions 3 x 3 with padding 1 (the spatial size is kept):

    a1 = swish(GN1(x))          h1 = conv1(a1)           (C_in -> C_out)
    a2 = swish(GN2(h1))         h2 = conv2(a2)           (C_out -> C_out)
    skip = x                    if C_in == C_out
         = conv_skip(x)  (1x1)  otherwise
    y = skip + h2

Backward (the sum node copies dy to both branches; the two branch gradients of
x add up, derivation in docs/derivations/resblock.md):

    dh2 = dy                     dskip = dy
    da2 -> dh1 through conv2, swish, GN2;  da1 -> dx_main through conv1, swish, GN1
    dx = dx_main + (dy  or  conv_skip^T dy)

No non-differentiable points (GroupNorm has eps > 0, swish is smooth).
``norm_groups`` is the *largest* number of GroupNorm groups to use; the block uses
gcd(norm_groups, C) so that any channel count works (OccWorld uses 32 groups).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..nn.backend import resolve_ops
from ..core.checks import check_array
from ..nn.conv2d import Conv2d
from ..nn.group_norm import GroupNorm
from ..nn.module import Module, prefix_grads

__all__ = ["ResBlock", "ResBlockCache", "norm_groups_for", "NormSwish", "NormSwishCache"]


def norm_groups_for(channels: int, max_groups: int) -> int:
    """The GroupNorm group count used for ``channels``: gcd(channels, max_groups) >= 1."""
    if channels < 1 or max_groups < 1:
        raise ValueError(f"norm_groups_for: channels={channels} and max_groups={max_groups} "
                         "must be >= 1")
    return math.gcd(channels, max_groups)


class NormSwishCache(NamedTuple):
    norm: tuple     # GroupNorm cache
    act: tuple      # SiLU cache


class NormSwish(Module):
    """a = swish(GN(x)), the pre-activation used before every conv. params: gamma, beta.

    ``kernel``: "numba" (the fused twins of ``rwref.nn.fast``) or "numpy" (the reference
    ``rwref.nn.group_norm`` and ``rwref.nn.activations``); same caches either way."""

    def __init__(self, channels: int, max_groups: int, dtype=np.float32, kernel: str = "numba"):
        super().__init__()
        self.ops = resolve_ops(kernel)
        self.add("norm", GroupNorm(norm_groups_for(channels, max_groups), channels, dtype=dtype,
                                   ops=self.ops))

    def forward(self, x):
        n, c_norm = self.norm.forward(x)
        a, c_act = self.ops.silu_forward(n)
        return a, NormSwishCache(c_norm, c_act)

    def backward(self, da, cache: NormSwishCache):
        dn = self.ops.silu_backward(da, cache.act).dx
        d, g = self.norm.backward(dn, cache.norm)
        return d, prefix_grads("norm", g)


class ResBlockCache(NamedTuple):
    pre1: NormSwishCache
    conv1: tuple
    pre2: NormSwishCache
    conv2: tuple
    skip: tuple | None      # conv_skip cache, None for the identity skip


class ResBlock(Module):
    """params: pre1.norm.{gamma,beta}, conv1.{W,b}, pre2.norm.*, conv2.*, [skip.{W,b}]."""

    def __init__(self, rng: np.random.Generator, c_in: int, c_out: int, max_groups: int = 8,
                 dtype=np.float32, kernel: str = "numba"):
        super().__init__()
        self.c_in, self.c_out = c_in, c_out
        self.add("pre1", NormSwish(c_in, max_groups, dtype, kernel))
        self.add("conv1", Conv2d(rng, c_in, c_out, 3, padding=1, dtype=dtype))
        self.add("pre2", NormSwish(c_out, max_groups, dtype, kernel))
        self.add("conv2", Conv2d(rng, c_out, c_out, 3, padding=1, dtype=dtype))
        if c_in != c_out:
            self.add("skip", Conv2d(rng, c_in, c_out, 1, dtype=dtype))

    def forward(self, x):
        """x (B, C_in, H, W) -> y (B, C_out, H, W)."""
        check_array("x", x, (None, self.c_in, None, None))
        a1, c_pre1 = self.pre1.forward(x)
        h1, c_conv1 = self.conv1.forward(a1)
        a2, c_pre2 = self.pre2.forward(h1)
        h2, c_conv2 = self.conv2.forward(a2)
        if self.c_in != self.c_out:
            skip, c_skip = self.skip.forward(x)
        else:
            skip, c_skip = x, None
        return skip + h2, ResBlockCache(c_pre1, c_conv1, c_pre2, c_conv2, c_skip)

    def backward(self, dy, cache: ResBlockCache):
        grads = {}
        d, g = self.conv2.backward(dy, cache.conv2)
        grads.update(prefix_grads("conv2", g))
        d, g = self.pre2.backward(d["dx"], cache.pre2)
        grads.update(prefix_grads("pre2", g))
        d, g = self.conv1.backward(d["dx"], cache.conv1)
        grads.update(prefix_grads("conv1", g))
        d, g = self.pre1.backward(d["dx"], cache.pre1)
        grads.update(prefix_grads("pre1", g))
        dx = d["dx"]
        if cache.skip is not None:
            ds, g = self.skip.backward(dy, cache.skip)
            grads.update(prefix_grads("skip", g))
            dx = dx + ds["dx"]
        else:
            dx = dx + dy
        return {"dx": dx}, grads
