"""The 3D-convolution stem of the tokenizer (``--encoder 3d``; paper §III-B, Eq. 8 and 10).

The paper: "We first utilize a 3D convolutional neural network to encode the occupancy
data, with the output being a continuous latent space representation denoted as f. The
encoder q_phi(s|o) maps the input f to the latent space s." With ``--encoder 3d`` the
class-embedded grid therefore goes through 3D convolutions over (X, Y, Z) *before* the
height is folded into channels for the 2D trunk (Eq. 8), and the decoder mirrors it: the
2D trunk's output is unfolded back to a volume and goes through the same kind of stem
before the tied class head (Eq. 10). ``--encoder 2d`` (the default) has no stem.

One stem is a residual block at full resolution that keeps the C = E channels of the
class embedding, v (B, C, Z, X, Y) -> y (B, C, Z, X, Y): one 3 x 3 x 3 convolution, then a
per-voxel (1 x 1 x 1) linear map,

    h1 = W1 * v                   conv3d 3 x 3 x 3, padding 1, C -> C, no bias (below)
    a1 = swish(GN(h1))            GroupNorm with gcd(C, max_groups) groups, swish u sigma(u)
    h2 = W2 a1 + b2               conv3d 1 x 1 x 1, C -> C
    y  = v + h2

The identity path keeps the embedding (and, on the decoder side, the 2D trunk's output)
visible to what follows, so the 2D encoder is the special case h2 = 0; the 3 x 3 x 3
convolution adds each voxel's neighbourhood across heights, which the folded 2D trunk
sees only through its first 3 x 3 conv over all Z E channels at once. Keeping C = E
keeps the folded sizes (Z E channels into the 2D encoder, out of the 2D decoder) and the
tied head unchanged (docs/paper-notes.md, "3D stem"). One 3 x 3 x 3 convolution, not
two: at full resolution its im2col copy is C 27 X Y Z entries, and with a second one the
tiny preset's training step took 2.1-2.6x the 2D encoder's; with one it takes 1.6-2.0x
(one iteration, amvae, B = 2, 2 cores). The first
convolution has no bias: GroupNorm right after it subtracts each group's mean, which
cancels a bias exactly when a group is one channel (the presets: E = 8 channels, 8
groups), so b1 would be a parameter whose gradient is always zero.

Backward, with ybar = dL/dy (the sum node copies it onto both branches):

    dh2 = ybar;   da1 = W2^T dh2,  dW2 = dh2 a1^T,  db2 = sum dh2     (the 1 x 1 x 1 conv)
    dh1 = GN^T(swish'(GN(h1)) da1)                 (gamma, beta gradients out of the same call)
    dv  = ybar + conv3d^T_W1(dh1)                   dW1 out of the same call

Each factor is an existing op backward (``rwref.nn.conv3d``, ``rwref.nn.group_norm``,
``rwref.nn.activations``); the sum node is the one of the residual block,
docs/derivations/resblock.md §1. No non-differentiable points.

Layouts. The 2D trunk's folded layout is (B, Z C, X, Y) with channel z C + c
(``class_embedding.py``); the stem's volume is channels-first with the height first,
(B, C, Z, X, Y), and its kernels are W (C_out, C_in, kz, kx, ky) (PyTorch's Conv3d with
D = Z, H = X, W = Y). Height first because the convolution is the same over any order
of the three axes, but im2col copies runs along the last one: Y (100 at the tiny
preset) copies ~1.6x faster than Z (8), and the fold keeps every X-Y plane contiguous.
:func:`volume_from_folded` and :func:`folded_from_volume` convert between the two
layouts; both are permutations, so each one's adjoint (its backward) is the other.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from ..nn.conv3d import Conv3d
from ..nn.module import Module, prefix_grads

from .resblock import NormSwish, NormSwishCache

__all__ = ["Stem3D", "Stem3DCache", "volume_from_folded", "folded_from_volume"]


def volume_from_folded(x: np.ndarray, Z: int) -> np.ndarray:
    """x (B, Z C, X, Y) -> v (B, C, Z, X, Y) contiguous with v[b, c, z] = x[b, z C + c]."""
    check_array("x", x, (None, None, None, None), finite=False)
    B, ZC, X, Y = x.shape
    if Z < 1 or ZC % Z:
        raise ValueError(f"x: {ZC} channels are not a multiple of the height Z={Z}")
    return np.ascontiguousarray(x.reshape(B, Z, ZC // Z, X, Y).transpose(0, 2, 1, 3, 4))


def folded_from_volume(v: np.ndarray) -> np.ndarray:
    """(B, C, Z, X, Y) -> (B, Z C, X, Y) contiguous, the inverse of :func:`volume_from_folded`."""
    check_array("v", v, (None, None, None, None, None), finite=False)
    B, C, Z, X, Y = v.shape
    return np.ascontiguousarray(v.transpose(0, 2, 1, 3, 4).reshape(B, Z * C, X, Y))


class Stem3DCache(NamedTuple):
    conv1: tuple            # Conv3dCache
    pre2: NormSwishCache    # GroupNorm + swish on h1
    conv2: tuple            # Conv3dCache


class Stem3D(Module):
    """params: conv1.W (C, C, 3, 3, 3) (kernel axes kz, kx, ky), pre2.norm.{gamma,beta} (C,),
    conv2.W (C, C, 1, 1, 1), conv2.b (C,)."""

    def __init__(self, rng: np.random.Generator, channels: int, max_groups: int = 8,
                 dtype=np.float32, kernel: str = "numba"):
        super().__init__()
        if channels < 1:
            raise ValueError(f"Stem3D: channels must be >= 1, got {channels}")
        self.channels = channels
        self.add("conv1", Conv3d(rng, channels, channels, 3, padding=1, bias=False, dtype=dtype))
        self.add("pre2", NormSwish(channels, max_groups, dtype, kernel))
        self.add("conv2", Conv3d(rng, channels, channels, 1, dtype=dtype))

    def forward(self, v):
        """v (B, C, Z, X, Y) -> (y = v + conv2(swish(GN(conv1(v)))) like v, Stem3DCache)."""
        check_array("v", v, (None, self.channels, None, None, None))
        h1, c_conv1 = self.conv1.forward(v)
        a1, c_pre2 = self.pre2.forward(h1)
        h2, c_conv2 = self.conv2.forward(a1)
        return v + h2, Stem3DCache(c_conv1, c_pre2, c_conv2)

    def backward(self, dy, cache: Stem3DCache):
        """dy (B, C, Z, X, Y) -> ({"dv": like v}, grads with the keys of ``params``)."""
        check_array("dy", dy, cache.conv1.x_shape, finite=False)
        grads = {}
        d, g = self.conv2.backward(dy, cache.conv2)
        grads.update(prefix_grads("conv2", g))
        d, g = self.pre2.backward(d["dx"], cache.pre2)
        grads.update(prefix_grads("pre2", g))
        d, g = self.conv1.backward(d["dx"], cache.conv1)
        grads.update(prefix_grads("conv1", g))
        return {"dv": dy + d["dx"]}, grads
