"""Anchors -> Gaussians (Scaffold-GS-inspired): one Gaussian per voxel anchor and camera.

The paper places "anchor points with a learnable scale at the centre of each
voxel"; "the attributes of each anchor are determined based on the relative
distance and viewing direction between the camera and the anchor". Our reading
(docs/paper-notes.md), for anchor n seen by camera v (``geometry.gaussian_frustum``):

    r     = mu_n - c_v                       (anchor minus camera centre, ego frame)
    z_in  = [f_n, r / |r|, |r| / DIST_SCALE] (Cv + 4 inputs: feature, view direction, distance)
    m     = W2 silu(W1 z_in + b1) + b2       (the attribute MLP, 1 + 17 outputs)

    opacity    o  = sigmoid(density_n + m_0)                 view-dependent opacity
    semantics  p  = softmax(sem_n + m_{1..17})               a class-probability vector
    colour     s  = [p_0 .. p_16, 0]                         18 channels; channel 17 (free)
                                                             comes only from the background
    mean       mu_n (the voxel centre, fixed),  rotation = identity (quaternion (1, 0, 0, 0))
    scale      sigma = voxel_size * exp(log_scale)           (3,), learnable, shared by
                                                             all anchors (per axis)

Free space is transparent: a voxel is "free" because its opacity is ~0, never
because it carries a free class. The rendered semantic image (Eq. 5 with the
one-hot free background) is then a probability vector over the 18 classes at
every pixel: sum_i alpha_i T_i sum_c s_ic + T_final = 1.

Why one shared scale and not one per anchor: the anchors are a fixed grid in
the ego frame, shared by every scene, so a per-anchor parameter would memorise
positions rather than describe scenes. W2, b2 start at zero: at initialisation
the Gaussians are exactly the voxel head's (o = sigmoid(density), p = softmax(sem)).

Backward, with cotangents do (M,), ds (M, 18), dsigma (M, 3):

    dlogit_o = do o (1 - o)                     -> ddensity_n, dm_0
    dp       = ds[:, :17];  dz = p (dp - <p, dp>)   (softmax^T) -> dsem_n, dm_{1..17}
    (dz_in, dW1, db1, dW2, db2) = MLP^T(dm)     -> dfeatures_n = dz_in[:, :Cv]
    dlog_scale = sum_n dsigma_n * sigma         (the direction/distance inputs are constants)

Smooth everywhere. Shapes: density (M,), sem (M, 17), features (M, Cv),
rel (M, 3) -> opacities (M,), colours (M, 18), scales (M, 3). M = the anchors
one camera sees.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..nn.activations import silu_backward, silu_forward, stable_sigmoid
from ..nn.checks import check_array
from ..nn.linear import Linear
from ..nn.module import Module, prefix_grads
from ..nn.softmax import stable_softmax
from .voxel_head import NUM_SEM_CLASSES

__all__ = ["AnchorDecoder", "AnchorCache", "NUM_CHANNELS", "FREE_CHANNEL", "DIST_SCALE",
           "SCALE_INIT"]

NUM_CHANNELS = NUM_SEM_CLASSES + 1    # rendered semantic channels: 17 classes + free
FREE_CHANNEL = NUM_SEM_CLASSES        # 17
DIST_SCALE = 40.0                     # m: the half-extent of the Occ3D range
SCALE_INIT = 0.5                      # sigma = 0.5 voxel at initialisation


class AnchorCache(NamedTuple):
    z_in: tuple            # Linear cache of layer 1
    act: tuple             # SiLU cache
    l2: tuple              # Linear cache of layer 2
    opacity: np.ndarray    # (M,)
    probs: np.ndarray      # (M, 17)
    sigma: np.ndarray      # (3,)
    feat_channels: int


class AnchorDecoder(Module):
    """params: mlp1.W (H, Cv + 4), mlp1.b (H,), mlp2.W (18, H), mlp2.b (18,), log_scale (3,)."""

    def __init__(self, rng: np.random.Generator, feat_channels: int, hidden: int,
                 dtype=np.float32):
        super().__init__()
        self.feat_channels = int(feat_channels)
        self.add("mlp1", Linear(rng, feat_channels + 4, hidden, dtype=dtype))
        self.add("mlp2", Linear(rng, hidden, 1 + NUM_SEM_CLASSES, dtype=dtype))
        self.params["mlp2.W"][...] = 0.0
        self.params["mlp2.b"][...] = 0.0
        self.params["log_scale"] = np.full(3, np.log(SCALE_INIT), dtype)

    def scales(self, voxel_size: float) -> np.ndarray:
        """(3,) Gaussian standard deviations sigma = voxel_size * exp(log_scale)."""
        return voxel_size * np.exp(self.params["log_scale"])

    def forward(self, density, sem, features, rel, voxel_size: float):
        """-> ((opacities (M,), colours (M, 18), scales (M, 3)), AnchorCache)."""
        dims = check_array("density", density, ("M",))
        check_array("sem", sem, ("M", NUM_SEM_CLASSES), dims)
        check_array("features", features, ("M", self.feat_channels), dims)
        check_array("rel", rel, ("M", 3), dims)
        dt = features.dtype
        dist = np.linalg.norm(rel, axis=1, keepdims=True)
        z_in = np.concatenate([features, rel / dist, dist / DIST_SCALE], axis=1).astype(dt)
        a1, c1 = self.mlp1.forward(z_in)
        h1, cact = silu_forward(a1)
        m, c2 = self.mlp2.forward(h1)
        opacity = stable_sigmoid(density + m[:, 0])
        probs = stable_softmax(sem + m[:, 1:], axis=1)
        colours = np.concatenate([probs, np.zeros((probs.shape[0], 1), probs.dtype)], axis=1)
        sigma = self.scales(voxel_size).astype(dt)
        scales = np.broadcast_to(sigma, (probs.shape[0], 3)).copy()
        return (opacity, colours, scales), AnchorCache(c1, cact, c2, opacity, probs, sigma,
                                                        self.feat_channels)

    def backward(self, dopacity, dcolours, dscales, cache: AnchorCache):
        """-> ({"ddensity" (M,), "dsem" (M, 17), "dfeatures" (M, Cv)}, grads)."""
        o, p = cache.opacity, cache.probs
        M = o.shape[0]
        check_array("dopacity", dopacity, (M,), finite=False)
        check_array("dcolours", dcolours, (M, NUM_CHANNELS), finite=False)
        check_array("dscales", dscales, (M, 3), finite=False)
        dlogit_o = dopacity * o * (1 - o)
        dp = dcolours[:, :NUM_SEM_CLASSES]
        dz = p * (dp - np.sum(p * dp, axis=1, keepdims=True))
        dm = np.concatenate([dlogit_o[:, None], dz], axis=1).astype(o.dtype)
        d2, g2 = self.mlp2.backward(dm, cache.l2)
        da1 = silu_backward(d2["dx"], cache.act).dx
        d1, g1 = self.mlp1.backward(da1, cache.z_in)
        grads = {**prefix_grads("mlp1", g1), **prefix_grads("mlp2", g2),
                 "log_scale": (dscales.sum(axis=0) * cache.sigma).astype(o.dtype)}
        dfeat = d1["dx"][:, :cache.feat_channels]
        return {"ddensity": dlogit_o, "dsem": dz, "dfeatures": dfeat}, grads
