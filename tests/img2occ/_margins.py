"""Distances of an Img2Occ forward from the rasterizer's discontinuities (for gradchecks).

A finite difference is only meaningful where the rendered maps are smooth in the
parameters. The compositor jumps where o G crosses 1/255 (skip) or 0.999 (clamp),
where T (1 - alpha) crosses 1e-4 (early stop), and where an integer radius
ceil(3.33 sqrt(Sigma'_kk)) changes (tile binning, off-image cut); the model's
liveness cut o >= 1/255 jumps too. This helper recomputes, with its own
per-pixel loop, every Gaussian-pixel pair that the loss can see (the labelled
pixels) and reports the smallest relative margins. It shares no code with the
compositor except the projection.
"""

from __future__ import annotations

import math

import numpy as np

from rwref.splat.projection import project_forward

ALPHA_MAX, ALPHA_MIN, T_MIN, TS = 0.999, 1.0 / 255.0, 1e-4, 16


def forward_margins(model, inputs, targets) -> dict:
    """Smallest relative margins over the labelled pixels of every camera."""
    (vout, maps), cache = model.forward(inputs)
    geom = inputs.geometry
    H, W = geom.image_hw
    out = dict(skip=np.inf, clamp=np.inf, stop=np.inf, live=np.inf, radius=np.inf, pairs=0)
    for v, cam in enumerate(cache.cameras):
        o_all = cam.anchors.opacity
        if o_all.size:
            out["live"] = min(out["live"], float(np.min(np.abs(255.0 * o_all - 1.0))))
        idx = cam.idx[cam.live]
        if idx.size == 0:
            continue
        quats = np.tile([1.0, 0, 0, 0], (idx.size, 1))
        m = camera_margins(geom.centres[idx], quats, cam.anchors.sigma[cam.live].astype(np.float64),
                           cam.anchors.opacity[cam.live], geom.viewmats[v], geom.Ks[v], W, H,
                           targets.mask[v])
        out = merge_margins(out, m)
    return out


def merge_margins(a: dict, b: dict) -> dict:
    """The smaller margin of each kind, the pairs added."""
    return {k: (a[k] + b[k] if k == "pairs" else min(a[k], b[k])) for k in a}


def camera_margins(means, quats, scales, opacities, viewmat, K, W, H, pixels) -> dict:
    """Margins of one camera's Gaussians over the pixels (H, W) bool the loss sees
    (``live`` is inf: the liveness cut is the model's, see ``forward_margins``)."""
    skip = clamp = stop = radius = np.inf
    n_pairs = 0
    proj, _ = project_forward(means, quats, scales, viewmat, K, W, H)
    a, b, c = proj.conics.T
    det = a * c - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        cov_xx, cov_yy = c / det, a / det                      # diagonal of Sigma'
        ext = 3.33 * np.sqrt(np.stack([cov_xx, cov_yy], 1))
        # a culled row (conic 0) makes this NaN, which min() in merge_margins passes over
        radius = float(np.min(np.abs(ext - np.round(ext))))
    r = proj.radii
    order = sorted(range(means.shape[0]), key=lambda i: (float(proj.depths[i]), i))
    for (i_pix, j_pix) in zip(*np.nonzero(pixels)):
        tx, ty = j_pix // TS, i_pix // TS
        T = 1.0
        for g in order:
            if r[g, 0] <= 0 or r[g, 1] <= 0:
                continue
            u, vv = proj.means2d[g]
            if not (math.floor(u / TS - r[g, 0] / TS) <= tx < math.ceil(u / TS + r[g, 0] / TS)
                    and math.floor(vv / TS - r[g, 1] / TS) <= ty
                    < math.ceil(vv / TS + r[g, 1] / TS)):
                continue
            dx, dy = j_pix + 0.5 - u, i_pix + 0.5 - vv
            s = 0.5 * (a[g] * dx * dx + c[g] * dy * dy) + b[g] * dx * dy
            og = float(opacities[g]) * math.exp(-s)
            n_pairs += 1
            skip = min(skip, abs(og / ALPHA_MIN - 1.0))
            clamp = min(clamp, abs(og / ALPHA_MAX - 1.0))
            alpha = min(og, ALPHA_MAX)
            if alpha < ALPHA_MIN:
                continue
            nt = T * (1.0 - alpha)
            stop = min(stop, abs(nt / T_MIN - 1.0))
            if nt <= T_MIN:
                break
            T = nt
    return dict(skip=skip, clamp=clamp, stop=stop, live=np.inf, radius=radius, pairs=n_pairs)
