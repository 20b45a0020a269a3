"""Surface layers: where a thin class lies inside a coarse voxel, chosen from 2D labels.

The network predicts at the preset grid (0.8 m for ``tiny``), and ``labels.npz`` is
written at Occ3D's 0.4 m. Copying each coarse voxel into its whole f x f x f block
(``labels.upsample_to_occ3d``) is right for volumes (a car, a wall) but wrong for
surfaces: the road is one 0.4 m layer thick, so a copied 0.8 m road voxel puts
road into a second, empty layer, and the road's IoU at 0.4 m can be at most about
one half even for a perfect coarse prediction.

Which of the f fine layers of a block holds a class is a fact about the ground,
not about the model, and the 2D labels tell it. Every labelled pixel with its
LiDAR depth back-projects to an ego point p (``geometry.backproject_pixels``);
its fine layer inside its coarse voxel is

    s(p) = floor((p_z - z_min) / fine) mod f          (fine = coarse / f = 0.4 m)

For each class c, n_c[s] counts the labelled training points of class c in layer s.
The class is a *surface at layer s** when one layer holds most of them:

    share_c = max_s n_c[s] / sum_s n_c[s] >= SURFACE_SHARE (0.9),   s* = argmax_s n_c[s]

and it has at least MIN_POINTS points (too few points decide nothing). A class
that is not a surface keeps the whole block. Up-sampling then writes a surface
class only into layer s* of its block; the other fine layers of that block become
free. Nothing 3D is read: the rule uses the same 2D labels as training, as the
occupancy threshold does (``calibrate.py``).

Shapes: points (N, 3), classes (N,) ints 0..16, counts (17, f), layers (17,) int
with -1 = whole block, fine class grids (f X, f Y, f Z) uint8 with 17 = free.
"""

from __future__ import annotations

import numpy as np

from ..config import GridConfig
from ..data.classes import FREE
from ..core.checks import check_array, check_shape

__all__ = ["SURFACE_SHARE", "MIN_POINTS", "NUM_CLASSES", "layer_counts", "choose_surface_layers",
           "apply_surface_layers", "calibrate_surface_layers"]

SURFACE_SHARE = 0.9   # a class is a surface if this share of its points lies in one fine layer
MIN_POINTS = 100      # fewer labelled points than this: keep the whole block
NUM_CLASSES = 17      # classes 0..16 (17 = free is never written by a label)


def layer_counts(points: np.ndarray, classes: np.ndarray, grid: GridConfig,
                 factor: int) -> np.ndarray:
    """(17, f) int64: labelled points of each class per fine layer of their coarse voxel.

    Points outside the grid are skipped (they belong to no voxel)."""
    check_array("points", points, ("N", 3))
    check_shape("classes", classes, (points.shape[0],))
    if factor < 1:
        raise ValueError(f"factor must be >= 1, got {factor}")
    classes = np.asarray(classes)
    if classes.size and (classes.min() < 0 or classes.max() >= NUM_CLASSES):
        raise ValueError(f"classes: expected labels 0..{NUM_CLASSES - 1}, got "
                         f"{int(classes.min())}..{int(classes.max())}")
    lo, hi = np.asarray(grid.range_min), np.asarray(grid.range_max)
    inside = np.all((points >= lo) & (points < hi), axis=1)
    fine = grid.voxel_size / factor
    layer = np.floor((points[inside, 2] - lo[2]) / fine).astype(np.int64) % factor
    counts = np.zeros((NUM_CLASSES, factor), np.int64)
    np.add.at(counts, (classes[inside].astype(np.int64), layer), 1)
    return counts


def choose_surface_layers(counts: np.ndarray, min_share: float = SURFACE_SHARE,
                          min_points: int = MIN_POINTS) -> np.ndarray:
    """(17, f) counts -> (17,) int: the surface layer s* of each class, -1 = whole block."""
    check_shape("counts", counts, (NUM_CLASSES, "f"))
    if not 0.5 < min_share <= 1.0:
        raise ValueError(f"min_share must be in (0.5, 1], got {min_share}")
    total = counts.sum(axis=1)
    best = counts.argmax(axis=1)
    share = counts.max(axis=1) / np.maximum(total, 1)
    surface = (total >= min_points) & (share >= min_share) & (counts.shape[1] > 1)
    return np.where(surface, best, -1).astype(np.int64)


def apply_surface_layers(fine: np.ndarray, layers: np.ndarray, factor: int) -> np.ndarray:
    """Free the fine voxels of each surface class outside its layer (a new array).

    ``fine`` is an up-sampled class grid whose z axis starts at the coarse grid's
    z_min, so fine layer k lies in layer k mod f of its coarse voxel.
    """
    check_shape("fine classes", fine, ("X", "Y", "Z"))
    check_shape("layers", layers, (NUM_CLASSES,))
    if fine.shape[2] % factor:
        raise ValueError(f"fine classes: z size {fine.shape[2]} is not a multiple of {factor}")
    out = fine.copy()
    sub = np.arange(fine.shape[2]) % factor                   # (Z,) layer inside the block
    for c in np.flatnonzero(layers >= 0):
        wrong_layer = (sub != layers[c])[None, None, :]
        out[(out == c) & wrong_layer] = FREE
    return out


def calibrate_surface_layers(dataset, spec, factor: int, num_samples: int = 8) -> dict:
    """Count the labelled points of ``num_samples`` evenly spaced samples of ``dataset``
    -> {"layers": [17 ints], "counts": [[f ints] x 17], "share": SURFACE_SHARE, ...}."""
    from .geometry import backproject_pixels
    from .inputs import load_2d_sample
    counts = np.zeros((NUM_CLASSES, factor), np.int64)
    n = min(num_samples, len(dataset))
    for k in np.linspace(0, len(dataset) - 1, n).astype(int):
        _, K, cam_to_ego, t = load_2d_sample(spec, dataset, int(k), np.float64)
        v, i, j = np.nonzero(t.mask)
        pts = backproject_pixels(v, i, j, t.depth[v, i, j], K, cam_to_ego)
        counts += layer_counts(pts, t.labels[v, i, j], spec.grid, factor)
    layers = choose_surface_layers(counts)
    return {"layers": layers.tolist(), "counts": counts.tolist(), "share": SURFACE_SHARE,
            "min_points": MIN_POINTS, "factor": int(factor), "samples": int(n)}
