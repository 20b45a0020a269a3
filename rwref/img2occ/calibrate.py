"""Choosing the occupancy threshold from 2D labels only (no 3D ground truth).

A voxel's opacity o = sigmoid(density) is not a calibrated occupancy probability:
a surface seen at a grazing angle (the road) is crossed by several Gaussians, so
each needs only a small o for the pixel to be opaque, while a wall seen
head-on needs a large one. Thresholding at an a-priori 0.5 therefore loses most
of the ground. We pick the threshold the way a LiDAR would judge the labels:

    for each candidate tau, the occupancy grid B_tau = (o > tau) (voxels some
    camera sees); for labelled pixels p of training images, march the camera
    ray through B_tau (steps of half a voxel) to its first occupied voxel at
    camera depth z_tau(p);  score(tau) = fraction of pixels with
    |z_tau(p) - d_p| <= voxel_size (a ray with no hit counts as wrong).
    tau* = argmax score (the smallest tau on ties).

Only the 2D LiDAR depths of the training split are used, the same labels as
training. ``rwref train img2occ`` writes tau* to RUN_DIR/calibration.json (and
copies it into RUN_DIR/metrics.json); ``rwref labels generate`` reads
calibration.json beside the checkpoint unless ``--threshold`` is given.

Shapes: opacity (X, Y, Z), seen (X, Y, Z) bool, K (V, 3, 3), cam_to_ego
(V, 4, 4), depth / mask (V, H, W).
"""

from __future__ import annotations

import numpy as np

from ..config import GridConfig
from ..core.checks import check_shape

__all__ = ["CANDIDATES", "first_hit_depths", "threshold_scores", "calibrate_threshold"]

CANDIDATES = (0.03, 0.05, 0.075, 0.1, 0.125, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7)


def first_hit_depths(opacity, seen, grid: GridConfig, K, cam_to_ego, pixels, taus,
                     max_depth: float = 60.0):
    """Camera depth of the first voxel with o > tau along each pixel's ray.

    pixels: (P, 3) int rows (camera v, row i, column j). Returns (len(taus), P),
    inf where the ray leaves without a hit.
    """
    check_shape("opacity", opacity, tuple(grid.shape))
    step = grid.voxel_size / 2
    z = np.arange(step, max_depth, step)                          # camera depths of the samples
    v, i, j = pixels[:, 0], pixels[:, 1], pixels[:, 2]
    d_cam = np.stack([(j + 0.5 - K[v, 0, 2]) / K[v, 0, 0], (i + 0.5 - K[v, 1, 2]) / K[v, 1, 1],
                      np.ones(len(v))], axis=1)                   # unit camera z
    d_ego = np.einsum("pij,pj->pi", cam_to_ego[v, :3, :3], d_cam)
    pts = cam_to_ego[v, None, :3, 3] + z[None, :, None] * d_ego[:, None, :]   # (P, S, 3)
    ijk = np.floor((pts - np.asarray(grid.range_min)) / grid.voxel_size).astype(np.int64)
    inside = np.all((ijk >= 0) & (ijk < np.array(grid.shape)), axis=2)
    ijk = np.where(inside[..., None], ijk, 0)
    o = np.where(inside & seen[ijk[..., 0], ijk[..., 1], ijk[..., 2]],
                 opacity[ijk[..., 0], ijk[..., 1], ijk[..., 2]], 0.0)
    run_max = np.maximum.accumulate(o, axis=1)                    # (P, S)
    out = np.full((len(taus), len(v)), np.inf)
    for t, tau in enumerate(taus):
        hit = run_max > tau
        first = np.argmax(hit, axis=1)
        out[t] = np.where(hit.any(axis=1), z[first], np.inf)
    return out


def threshold_scores(opacity, seen, grid, K, cam_to_ego, depth, mask, taus=CANDIDATES,
                     max_pixels: int = 4000, rng=None):
    """(len(taus),) fraction of labelled pixels whose first hit is within one voxel."""
    pix = np.argwhere(mask)
    if len(pix) == 0:
        return np.zeros(len(taus))
    if len(pix) > max_pixels:
        rng = rng or np.random.default_rng(0)
        pix = pix[rng.choice(len(pix), max_pixels, replace=False)]
    hits = first_hit_depths(opacity, seen, grid, K, cam_to_ego, pix, taus)
    d = depth[pix[:, 0], pix[:, 1], pix[:, 2]]
    return (np.abs(hits - d[None, :]) <= grid.voxel_size).mean(axis=1)


def calibrate_threshold(model, dataset, num_samples: int = 4, taus=CANDIDATES) -> tuple:
    """(tau*, {tau: score}) averaged over ``num_samples`` evenly spaced samples."""
    from ..nn.activations import stable_sigmoid
    from .inputs import prepare_sample
    from .previous_frame import with_previous_frame
    total = np.zeros(len(taus))
    n = min(num_samples, len(dataset))
    for k in np.linspace(0, len(dataset) - 1, n).astype(int):
        s = dataset[int(k)]
        inputs, targets = prepare_sample(s, model.spec, model.dtype)
        inputs = with_previous_frame(inputs, dataset, int(k), model.spec)   # stereo models
        vout, _ = model.volume_forward(inputs)
        total += threshold_scores(stable_sigmoid(vout.density_logit.astype(np.float64)),
                                  vout.count > 0, model.spec.grid, inputs.geometry.Ks,
                                  np.asarray(s.cam_to_ego, np.float64), targets.depth,
                                  targets.mask, taus)
    scores = total / max(n, 1)
    best = float(taus[int(np.argmax(scores))])
    return best, {float(t): float(sc) for t, sc in zip(taus, scores)}
