"""The voxel head: 3D convolutions from lifted volume features to density and semantics.

Input: the lifted image features (C, X, Y, Z) stacked with the constant
positional channels (``geometry.positional_channels``), as one volume
x (1, C + P, X, Y, Z). With w = vox_channels and ConvNormAct = conv3d -> GN -> SiLU:

    h1 = ConvNormAct(C + P -> w, 1x1x1)(x)                               (pointwise fusion)
    h2 = h1 + ConvNormAct(w -> w, 3x3x3)(h1)                             (residual)
    c  = ConvNormAct(w -> w, 3x3x3)(ConvNormAct(w -> w, 3x3x3, stride 2)(h2))  (X/2, Y/2, Z/2)
    h  = h2 + crop(upsample_nearest_x2(c))                               (anchor features)
    o  = Conv1x1x1(w -> 1 + 17 + 3)(h)

    density_logit = o[0]        (X, Y, Z)       opacity and occupancy come from it
    sem_logits    = o[1:18]     (17, X, Y, Z)   classes 0..16 (free is not a class here:
                                                 a free voxel is a transparent one)
    scale_logits  = o[18:21]    (3, X, Y, Z)    per-anchor log-scale modifiers (``anchors.py``;
                                                 their weights start at 0)
    features      = h           (w, X, Y, Z)    the anchors' features (``anchors.py``)

The first layer is pointwise: it mixes the lifted features, the depth evidence
and the position of each voxel (cheap: no im2col at full resolution). The
strided branch widens the receptive field (a ground plane or a wall is
recognised from a few metres around). The output conv's density bias starts at
``DENSITY_BIAS_INIT`` = -2 (opacity ~0.12), so the initial scene is a thin fog
rather than a wall in front of every camera.

Backward: the reverse chain; the three outputs' cotangents enter through o
(density and semantics) and directly at h (features). Smooth everywhere.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from ..nn.conv3d import Conv3d
from ..nn.module import Module, prefix_grads
from ..nn.upsample import upsample_nearest3d_backward, upsample_nearest3d_forward
from .blocks import ConvNormAct, conv_module_backward

__all__ = ["VoxelHead", "VoxelHeadCache", "NUM_SEM_CLASSES", "NUM_OUT", "DENSITY_BIAS_INIT"]

NUM_SEM_CLASSES = 17       # Occ3D classes 0..16 (17 = free is expressed by transparency)
NUM_OUT = 1 + NUM_SEM_CLASSES + 3   # density, semantics, log-scale modifiers
DENSITY_BIAS_INIT = -2.0


class VoxelHeadCache(NamedTuple):
    conv1: tuple
    conv2: tuple
    coarse1: tuple
    coarse2: tuple
    up: tuple
    out: tuple
    shape: tuple           # (X, Y, Z)


class VoxelHead(Module):
    """params under conv1., conv2., coarse1., coarse2., out. (see module docstring)."""

    def __init__(self, rng: np.random.Generator, in_channels: int, vox_channels: int,
                 dtype=np.float32):
        super().__init__()
        w = int(vox_channels)
        self.in_channels, self.vox_channels = int(in_channels), w
        self.add("conv1", ConvNormAct(rng, 3, in_channels, w, 1, 1, 0, dtype))
        self.add("conv2", ConvNormAct(rng, 3, w, w, 3, 1, 1, dtype))
        self.add("coarse1", ConvNormAct(rng, 3, w, w, 3, 2, 1, dtype))
        self.add("coarse2", ConvNormAct(rng, 3, w, w, 3, 1, 1, dtype))
        self.add("out", Conv3d(rng, w, NUM_OUT, 1, dtype=dtype))
        self.params["out.b"][0] = DENSITY_BIAS_INIT
        self.params["out.W"][1 + NUM_SEM_CLASSES:] = 0.0       # scales start as the global one

    def forward(self, x):
        """x (1, C + P, X, Y, Z) -> ((density_logit (X,Y,Z), sem_logits (17,X,Y,Z),
        scale_logits (3,X,Y,Z), features (w,X,Y,Z)), VoxelHeadCache)."""
        check_array("volume", x, (1, self.in_channels, "X", "Y", "Z"))
        X, Y, Z = x.shape[2:]
        h1, c1 = self.conv1.forward(x)
        r2, c2 = self.conv2.forward(h1)
        h2 = h1 + r2
        k1, ck1 = self.coarse1.forward(h2)
        k2, ck2 = self.coarse2.forward(k1)
        up, cup = upsample_nearest3d_forward(k2, 2)
        h = h2 + up[:, :, :X, :Y, :Z]
        o, cout = self.out.forward(h)
        k = 1 + NUM_SEM_CLASSES
        outs = (o[0, 0], o[0, 1:k], o[0, k:], h[0])
        return outs, VoxelHeadCache(c1, c2, ck1, ck2, cup, cout, (X, Y, Z))

    def backward(self, ddensity, dsem, dscale, dfeatures, cache: VoxelHeadCache):
        """Cotangents (X,Y,Z), (17,X,Y,Z), (3,X,Y,Z), (w,X,Y,Z) -> ({"dx": (1, C+P, X,Y,Z)},
        grads)."""
        X, Y, Z = cache.shape
        check_array("ddensity", ddensity, (X, Y, Z), finite=False)
        check_array("dsem", dsem, (NUM_SEM_CLASSES, X, Y, Z), finite=False)
        check_array("dscale", dscale, (3, X, Y, Z), finite=False)
        check_array("dfeatures", dfeatures, (self.vox_channels, X, Y, Z), finite=False)
        grads = {}
        do = np.concatenate([ddensity[None], dsem, dscale], axis=0)[None]
        d, g = conv_module_backward(self.out, do, cache.out)
        grads.update(prefix_grads("out", g))
        dh = d["dx"] + dfeatures[None]
        up_shape = tuple(2 * s for s in cache.up.x_shape[2:])
        dup = np.zeros(dh.shape[:2] + up_shape, dh.dtype)        # adjoint of the crop
        dup[:, :, :X, :Y, :Z] = dh
        dk2 = upsample_nearest3d_backward(dup, cache.up).dx
        d, g = self.coarse2.backward(dk2, cache.coarse2)
        grads.update(prefix_grads("coarse2", g))
        d, g = self.coarse1.backward(d["dx"], cache.coarse1)
        grads.update(prefix_grads("coarse1", g))
        dh2 = dh + d["dx"]
        d, g = self.conv2.backward(dh2, cache.conv2)
        grads.update(prefix_grads("conv2", g))
        dh1 = dh2 + d["dx"]
        d, g = self.conv1.backward(dh1, cache.conv1)
        grads.update(prefix_grads("conv1", g))
        return {"dx": d["dx"]}, grads
