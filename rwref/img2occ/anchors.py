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
    mean       mu_n = c_n, the voxel centre (fixed)
    rotation   identity (quaternion (1, 0, 0, 0))
    scale      sigma_n = voxel_size * exp(log_scale + b tanh(s_n / b)),  b = 1.5
                                                             log_scale (3,) learnable and
                                                             shared; s_n (3,) from the voxel
                                                             head (view-independent, per anchor)

Free space is transparent: a voxel is "free" because its opacity is ~0, never
because it carries a free class. The rendered semantic image (Eq. 5 with the
one-hot free background) is then a probability vector over the 18 classes at
every pixel: sum_i alpha_i T_i sum_c s_ic + T_final = 1.

Why the scale has a per-anchor part: a voxel grid splatted with round
Gaussians cannot reproduce its own surfaces. Rendering the *ground-truth*
occupancy of the tiny data with sigma = 0.5 voxel gives only 60 % of the LiDAR
labels and a median depth error of 3.5 m: the blobs of the thin road layer
stop the grazing camera rays metres early. Flat Gaussians on the ground and
thin ones in walls fix that, so the head predicts s_n (bounded by tanh: the
factor stays within e^(+-1.5)); the shared ``log_scale`` starts at
log(0.35, 0.35, 0.2) voxel, flatter than tall (measured: 78 % and 1.5 m with
the GT). Why the scale is predicted rather than a free parameter per anchor:
the anchors are a fixed grid in the ego frame, shared by every scene, so a
per-anchor parameter would memorise positions. Why no learnable offset of the
means (Scaffold-GS learns per-Gaussian offsets): a voxel grid has many Gaussians
at exactly the same camera depth, ordered by index; moving the means, even all
by one shared vector, changes the rounding of those depths and flips tied
pairs at random, a discontinuity in every direction of the offset (measured:
the central difference of the loss grows like 1/eps). With fixed means the
depth order is a constant. W2, b2 and the head's scale outputs start at zero:
at initialisation o = sigmoid(density), p = softmax(sem), sigma = the shared scale.

Backward, with cotangents do (M,), ds (M, 18), dsigma (M, 3):

    dlogit_o = do o (1 - o)                     -> ddensity_n, dm_0
    dp       = ds[:, :17];  dz = p (dp - <p, dp>)   (softmax^T) -> dsem_n, dm_{1..17}
    (dz_in, dW1, db1, dW2, db2) = MLP^T(dm)     -> dfeatures_n = dz_in[:, :Cv]
    g_n        = dsigma_n * sigma_n             (d / d(log sigma))
    dlog_scale = sum_n g_n,   ds_n = g_n (1 - tanh^2(s_n / b))
    (the direction and distance inputs are constants)

Smooth everywhere. Shapes: density (M,), sem (M, 17), scale_logits (M, 3),
features (M, Cv), rel (M, 3) -> opacities (M,), colours (M, 18), scales (M, 3).
M = the anchors one camera sees.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..nn.activations import silu_backward, silu_forward, stable_sigmoid
from ..core.checks import check_array
from ..nn.linear import Linear
from ..nn.module import Module, prefix_grads
from ..nn.softmax import stable_softmax
from .voxel_head import NUM_SEM_CLASSES

__all__ = ["AnchorDecoder", "AnchorCache", "NUM_CHANNELS", "FREE_CHANNEL", "DIST_SCALE",
           "SCALE_INIT"]

NUM_CHANNELS = NUM_SEM_CLASSES + 1    # rendered semantic channels: 17 classes + free
FREE_CHANNEL = NUM_SEM_CLASSES        # 17
DIST_SCALE = 40.0                     # m: the half-extent of the Occ3D range
SCALE_INIT = (0.35, 0.35, 0.2)        # sigma / voxel at initialisation (x, y, z)
SCALE_BOUND = 1.5                     # |log-scale modifier| < 1.5


class AnchorCache(NamedTuple):
    z_in: tuple            # Linear cache of layer 1
    act: tuple             # SiLU cache
    l2: tuple              # Linear cache of layer 2
    opacity: np.ndarray    # (M,)
    probs: np.ndarray      # (M, 17)
    sigma: np.ndarray      # (M, 3)
    tanh: np.ndarray       # (M, 3) tanh(s / b)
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
        self.params["log_scale"] = np.log(np.array(SCALE_INIT)).astype(dtype)

    def scales(self, voxel_size: float, scale_logits: np.ndarray | None = None) -> np.ndarray:
        """Standard deviations sigma = voxel * exp(log_scale + b tanh(s / b)): (M, 3), or
        the shared (3,) without ``scale_logits``."""
        base = self.params["log_scale"]
        if scale_logits is None:
            return voxel_size * np.exp(base)
        return voxel_size * np.exp(base + SCALE_BOUND * np.tanh(scale_logits / SCALE_BOUND))

    def forward(self, density, sem, scale_logits, features, rel, voxel_size: float):
        """-> ((opacities (M,), colours (M, 18), scales (M, 3)), AnchorCache)."""
        dims = check_array("density", density, ("M",))
        check_array("sem", sem, ("M", NUM_SEM_CLASSES), dims)
        check_array("scale_logits", scale_logits, ("M", 3), dims)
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
        th = np.tanh(scale_logits / SCALE_BOUND)
        sigma = (voxel_size * np.exp(self.params["log_scale"] + SCALE_BOUND * th)).astype(dt)
        return (opacity, colours, sigma), AnchorCache(c1, cact, c2, opacity, probs, sigma, th,
                                                       self.feat_channels)

    def backward(self, dopacity, dcolours, dscales, cache: AnchorCache):
        """-> ({"ddensity" (M,), "dsem" (M, 17), "dscale_logits" (M, 3), "dfeatures" (M, Cv)},
        grads)."""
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
        glog = dscales * cache.sigma                               # d / d(log sigma)
        grads = {**prefix_grads("mlp1", g1), **prefix_grads("mlp2", g2),
                 "log_scale": glog.sum(axis=0).astype(o.dtype)}
        dfeat = d1["dx"][:, :cache.feat_channels]
        dsl = (glog * (1 - cache.tanh ** 2)).astype(o.dtype)
        return {"ddensity": dlogit_o, "dsem": dz, "dscale_logits": dsl, "dfeatures": dfeat}, grads
