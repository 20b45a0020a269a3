"""The stereo depth head: the monocular depth logits plus a learned map of the temporal
matching cost (BEVStereo4D's idea, sized down; ``ModelSpec.stereo``).

Per camera v (shapes: C context channels, D depth bins, Hf x Wf the stride-4 feature map):

    F   = context features of the current keyframe       (V, C, Hf, Wf)   encoder.py
    F'  = context features of the previous keyframe, the same encoder run on its images,
          a constant (stop-gradient: no gradient reaches the encoder through F')
    c   = stereo_cost(F, F'; K_f, T_prev_from_cur, d_1..d_D)          (V, D, Hf, Wf)
    l   = l_mono + Conv1x1_{D->D}(c):   l[o] = l_mono[o] + b[o] + sum_k W[o, k] c[k]

d_1..d_D are the spec's depth-bin centres (``lifting.DepthBins``), the same depths the
lifting's distribution softmax(l) is over, so c[k] is the evidence for bin k.
K_f is the intrinsics of the feature map: the image K with its first two rows divided
by the encoder's stride s (``feature_intrinsics``). With pixel centres at index + 0.5 in
both (DESIGN.md §4, ``stereo_cost.py``), feature pixel j covers image pixels
s j .. s j + s - 1, whose centre is u = s (j + 0.5): u_f = u / s = (fx / s) x / z + cx / s.
``lifting.py`` samples the same feature maps at image pixels / s.

Initialisation: W = 0, b = 0, so l = l_mono exactly and a stereo model starts as the
monocular one; dW = sum dl c^T is not 0, so the branch learns from the first step.

Backward (cotangent dl of the logits):

    dl_mono = dl
    dW[o, k] = sum_{v, i, j} dl[v, o, i, j] c[v, k, i, j],   db[o] = sum_{v, i, j} dl[v, o, i, j]
    dc = W^T dl                                   (``rwref.nn.conv2d``'s backward)
    dF = stereo_cost_backward(dc).dfeat_cur       (dF' is dropped: F' is a constant)

The cost op has no non-differentiable point in the features; its validity mask and
interpolation cells depend on the geometry only (``stereo_cost.py``). ``backend`` picks
the op's twin: "numpy" (``stereo_cost.py``, the reference) or "numba"
(``fast/stereo_cost_numba.py``), as the model's renderer is picked.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.backend import backend_name
from ..core.checks import check_array
from ..nn.conv2d import conv2d_backward, conv2d_forward
from ..nn.module import Module
from . import stereo_cost
from .encoder import STRIDE
from .fast import stereo_cost_numba

__all__ = ["StereoDepthHead", "StereoHeadCache", "STEREO_COST_OPS", "feature_intrinsics",
           "stereo_cost_ops"]

# The twin pairs (forward, backward) of the matching cost, by backend name.
STEREO_COST_OPS = {
    "numpy": (stereo_cost.stereo_cost_forward, stereo_cost.stereo_cost_backward),
    "numba": (stereo_cost_numba.stereo_cost_forward, stereo_cost_numba.stereo_cost_backward),
}


def stereo_cost_ops(backend) -> tuple:
    """(forward, backward) of the cost for a ``backend=`` value: "numpy", "numba", "auto"
    (``rwref.core.backend``) or a renderer Backend (its ``name``)."""
    return STEREO_COST_OPS[backend_name(getattr(backend, "name", backend))]


def feature_intrinsics(Ks: np.ndarray, stride: int = STRIDE) -> np.ndarray:
    """(V, 3, 3) image intrinsics -> those of the stride-``stride`` feature map (float64):
    the first two rows divided by the stride (module docstring)."""
    check_array("Ks", np.asarray(Ks, np.float64), ("V", 3, 3))
    K = np.array(Ks, np.float64)
    K[:, :2] /= float(stride)
    return K


class StereoHeadCache(NamedTuple):
    cost: tuple                 # StereoCostCache or StereoCostNumbaCache
    conv: tuple                 # Conv2dCache of the 1x1 convolution on the cost
    backward: object            # the cost op's backward (the twin that ran forward)
    cost_values: np.ndarray     # (V, D, Hf, Wf) c, for inspection (the conv cache holds it too)


class StereoDepthHead(Module):
    """params: W (D, D, 1, 1), b (D,), both zero at initialisation (module docstring)."""

    def __init__(self, depth_bins: int, dtype=np.float32):
        super().__init__()
        D = int(depth_bins)
        self.params["W"] = np.zeros((D, D, 1, 1), dtype)
        self.params["b"] = np.zeros(D, dtype)

    def forward(self, feat_cur, feat_prev, K_feat, T_prev_from_cur, depths, mono_logits,
                backend="numba"):
        """feat_cur, feat_prev (V, C, Hf, Wf); K_feat (V, 3, 3) of the feature map;
        T_prev_from_cur (V, 4, 4); depths (D,) bin centres; mono_logits (V, D, Hf, Wf)
        -> (logits (V, D, Hf, Wf), StereoHeadCache). The cost op checks its own inputs."""
        D = self.params["W"].shape[0]
        dims = check_array("feat_cur", feat_cur, ("V", "C", "Hf", "Wf"))
        check_array("mono_logits", mono_logits, ("V", D, "Hf", "Wf"), dims)
        check_array("depths", np.asarray(depths), (D,), floating=False)
        fwd, bwd = stereo_cost_ops(backend)
        (cost, _), c_cost = fwd(feat_cur, feat_prev, K_feat, T_prev_from_cur, depths)
        delta, c_conv = conv2d_forward(cost, self.params["W"], self.params["b"])
        return mono_logits + delta, StereoHeadCache(c_cost, c_conv, bwd, cost)

    def backward(self, dlogits, cache: StereoHeadCache):
        """dlogits (V, D, Hf, Wf) -> ({"dfeat_cur", "dmono_logits"}, {"W", "b"}); no
        gradient for feat_prev (a constant) or the geometry."""
        g = conv2d_backward(dlogits, cache.conv)
        dfeat_cur = cache.backward(g.dx, cache.cost).dfeat_cur
        return {"dfeat_cur": dfeat_cur, "dmono_logits": dlogits}, {"W": g.dW, "b": g.db}
