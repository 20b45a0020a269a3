"""Reference case "stereo_cost": the temporal stereo matching cost (BEVStereo4D's idea,
``rwref.img2occ.stereo_cost``; the depth head adds a 1x1 map of it to the depth logits,
``stereo_head.py``), float64.

V = 2 cameras, C = 3 channels, a 5 x 6 feature map, D = 4 depth hypotheses (2, 4, 8,
16 m), random features, K the *feature map's* intrinsics (fx = 5.5, fy = 5.0, cx = 3.1,
cy = 2.4; no skew), T_prev_from_cur per camera a rigid motion (moved up to 1.5 m, turned and
pitched a few degrees: a point X of the current camera frame is R X + t in the
previous camera's frame). With pixel centres at index + 0.5:

    u = j + 0.5,  v = i + 0.5,  r = [(u - cx) / fx, (v - cy) / fy, 1]
    X' = R (d r) + t,   u' = fx X'_x / X'_z + cx,   v' = fy X'_y / X'_z + cy
    valid = X'_z > 0.1 m  and  0.5 <= u' <= W - 0.5  and  0.5 <= v' <= H - 0.5
    warped[v, d, p, c] = bilinear(feat_prev[v, c], (u', v'))  between the 4 pixel centres
                         around (u', v') (0 where not valid)
    cost[v, d, i, j]   = (1/C) sum_c feat_cur[v, c, i, j] warped[v, d, (i, j), c]

Intermediates: coords (V, D, H, W, 2) = (u', v') in pixels of the previous map (-1 where
X'_z <= 0.1), valid (V, D, H, W) (1 = valid), warped (V, D, H W, C). Output cost. Grads
(cotangent dcost) to feat_cur and feat_prev; the geometry (K, T, depths) is not learned.
The cost is bilinear in the two feature maps, so the gradients are exact and match central
differences; the only discontinuity is the validity edge, which every sample keeps
>= 0.09 px away from (asserted in tests/reference). Pitfalls and what they give: pixel
centres at the index (no + 0.5: every warp shifts by half a pixel), the image's K instead
of the feature map's, T inverted (the current camera seen from the previous one), a sum over
C instead of the mean, border (clamped) sampling instead of 0 outside, a validity rule of
0 <= u' <= W (samples in the outer half-pixel ring become valid).
"""

from __future__ import annotations

import numpy as np

from ..img2occ.stereo_cost import stereo_cost_backward, stereo_cost_forward, stereo_warp_coords
from .registry import case_arrays, case_group, register

__all__ = ["RERUN", "FORWARD", "validity_margin"]

V, C, H, W = 2, 3, 5, 6
DEPTHS = np.array([2.0, 4.0, 8.0, 16.0])
K_FEAT = np.array([[5.5, 0.0, 3.1], [0.0, 5.0, 2.4], [0.0, 0.0, 1.0]])


def _rigid(yaw_deg: float, pitch_deg: float, t) -> np.ndarray:
    """[R | t] with R = R_y(yaw) R_x(pitch) (camera axes: y down, so yaw turns left-right)."""
    a, b = np.deg2rad(yaw_deg), np.deg2rad(pitch_deg)
    Ry = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(b), -np.sin(b)], [0.0, np.sin(b), np.cos(b)]])
    T = np.eye(4)
    T[:3, :3] = Ry @ Rx
    T[:3, 3] = t
    return T


# camera 0 moved forward (the previous camera is behind it: t_z > 0 in its frame) and
# pitched; camera 1 moved sideways and a little up, turned and pitched. Chosen so that every
# sample is >= 0.09 px from the validity edges (90 % and 63 % of the samples are valid).
T_MOTION = np.stack([_rigid(-0.5, 5.0, [0.05, 0.0, 1.5]), _rigid(1.5, 4.0, [0.6, -0.1, 0.4])])


def validity_margin(coords: np.ndarray, in_front: np.ndarray) -> float:
    """The smallest distance (px) of an in-front sample from the validity edges
    0.5 and W - 0.5 (H - 0.5)."""
    u, v = coords[..., 0][in_front], coords[..., 1][in_front]
    return float(min(np.abs(u - 0.5).min(), np.abs(u - (W - 0.5)).min(),
                     np.abs(v - 0.5).min(), np.abs(v - (H - 0.5)).min()))



def _case(a: dict, dtype=np.float64) -> dict:
    f_cur = np.asarray(a["input.feat_cur"], dtype)
    f_prev = np.asarray(a["input.feat_prev"], dtype)
    K, T, depths = (np.asarray(a[f"input.{n}"], np.float64) for n in ("K", "T_prev_from_cur",
                                                                     "depths"))
    (cost, valid), cache = stereo_cost_forward(f_cur, f_prev, K, T, depths)
    g = stereo_cost_backward(np.asarray(a["cotangent.cost"], dtype), cache)
    coords, _ = stereo_warp_coords(K, T, depths, H, W)
    return case_arrays(
        inputs=case_group(a, "input"), cotangents=case_group(a, "cotangent"),
        intermediates=[("coords", coords), ("valid", valid.astype(np.float64)),
                       ("warped", cache.warped)],
        outputs={"cost": cost}, grad_inputs={"feat_cur": g.dfeat_cur, "feat_prev": g.dfeat_prev})


@register("stereo_cost", eqs=[], seed=191,
          float32={"*": (1e-4, 1e-6), "output.*": (2e-5, 1e-6), "intermediate.*": (1e-5, 1e-6),
                   "grad.*": (2e-5, 1e-6)})
def stereo_cost_case(rng):
    """The temporal stereo matching cost of 2 cameras' 5 x 6 x 3 feature maps over 4
    depths, with its gradients to both feature maps."""
    a = {"input.feat_cur": rng.standard_normal((V, C, H, W)),
         "input.feat_prev": rng.standard_normal((V, C, H, W)),
         "input.K": np.tile(K_FEAT, (V, 1, 1)), "input.T_prev_from_cur": T_MOTION.copy(),
         "input.depths": DEPTHS.copy(),
         "cotangent.cost": rng.standard_normal((V, len(DEPTHS), H, W))}
    return _case(a)


def _forward(a: dict) -> dict:
    (cost, _), _ = stereo_cost_forward(*(np.asarray(a[f"input.{n}"]) for n in
                                         ("feat_cur", "feat_prev", "K", "T_prev_from_cur",
                                          "depths")))
    return {"cost": cost}


# RERUN[case](arrays, dtype): the case recomputed from its stored inputs in dtype (the
# geometry stays float64); FORWARD[case](arrays): the outputs paired with the cotangents.
RERUN = {"stereo_cost": _case}
FORWARD = {"stereo_cost": _forward}
