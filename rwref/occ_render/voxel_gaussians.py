"""An occupancy grid -> one hard Gaussian per occupied voxel (Img2Occ's voxel anchors).

Img2Occ (``rwref/img2occ/anchors.py``) anchors one Gaussian at the centre of every
voxel, with the identity rotation and a scale in voxel units; a network predicts its
opacity and class probabilities. A *label* grid has no network: each voxel's class is
known, so its Gaussian gets the hard version of those attributes. For the voxel with
grid index n = (i, j, k) (DESIGN.md §4: indexed [x, y, z], ego frame x fwd, y left, z up),
class c_n = semantics[n] and mask bit m_n:

    kept       c_n != 17 (free)  and  m_n = 1             (free / masked voxels: no Gaussian)
    mean       mu_n = range_min + (n + 0.5) * v           v = the voxel size, the centre
    rotation   q_n  = (1, 0, 0, 0)                        (w, x, y, z): identity, R = I
    scale      s_n  = v * (0.35, 0.35, 0.2)               standard deviations (x, y, z):
                                                          Img2Occ's SCALE_INIT, Sigma = diag(s^2)
    opacity    o_n  = 0.999                               the compositor's alpha cap
    colour     e_c  in R^18, one-hot at c_n               channel 17 (free) stays 0

Rendered with the one-hot free background e_17 (Eq. 5), every pixel p gets

    S(p) = sum_i w_i e_{c_i} + T_final(p) e_17,    w_i = alpha_i T_i,   sum_c S_c(p) = 1,

so S(p) is a distribution over the 18 classes and its argmax is the class that covers
most of the pixel's ray weight (free where more than any class's weight passes through).

Why this scale. The Gaussians must tile the voxel surfaces that a camera sees, mostly
the road layer at grazing angles. anchors.py measured on the ground truth of the tiny
data that round sigma = 0.5 voxel blobs stop those rays metres early (60 % of the LiDAR
labels right), while (0.35, 0.35, 0.2) voxel, flatter than wide, gives 78 %. On eight
smoke samples (mask_camera) the rendered class matches the LiDAR label on 86 % of the
pixels both define with this scale, 79 % with round 0.5 voxel (median depth error
0.5 m vs 1.3 m); a smaller (0.3, 0.3, 0.15) gains under 1 % but leaves ~2 % more of
the labelled pixels uncovered (gaps between blobs). Why opacity 0.999 and not less:
alpha = min(0.999, o exp(-sigma)), so o = 0.999 makes a voxel's centre as opaque as
any Gaussian can be, and a hard label should hide what is behind it.

Nothing here is differentiable; this is a fixed conversion of labels.
Shapes: semantics (X, Y, Z) int, mask (X, Y, Z) bool or 0/1 or None -> N Gaussians:
means (N, 3), quats (N, 4), scales (N, 3), opacities (N,), colors (N, 18), classes (N,),
index (N, 3). Order: the voxels' C order (x slowest), so that the compositor's
index tie-break between equal camera depths is fixed by the grid.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..config import GridConfig
from ..data.classes import FREE, NUM_OCC3D_CLASSES
from ..eval.occupancy_metrics import check_occupancy
from ..img2occ.anchors import SCALE_INIT
from ..splat.composite import ALPHA_MAX
from ..viz.voxels import check_mask

__all__ = ["VoxelGaussians", "voxel_gaussians", "background", "HARD_OPACITY", "SCALE_VOXELS",
           "NUM_CHANNELS"]

NUM_CHANNELS = NUM_OCC3D_CLASSES      # 18 rendered channels: 17 classes + free (background)
HARD_OPACITY = ALPHA_MAX              # 0.999, the compositor's alpha cap
SCALE_VOXELS = SCALE_INIT             # sigma / voxel (x, y, z), as Img2Occ starts


class VoxelGaussians(NamedTuple):
    means: np.ndarray       # (N, 3) voxel centres, ego frame
    quats: np.ndarray       # (N, 4) (1, 0, 0, 0)
    scales: np.ndarray      # (N, 3) standard deviations in metres
    opacities: np.ndarray   # (N,)
    colors: np.ndarray      # (N, 18) one-hot class
    classes: np.ndarray     # (N,) uint8 class ids (0..16)
    index: np.ndarray       # (N, 3) int64 grid index (i, j, k) of each Gaussian


def background(dtype=np.float32) -> np.ndarray:
    """(18,) the one-hot free / sky channel composited with T_final (DESIGN.md §4)."""
    bg = np.zeros(NUM_CHANNELS, dtype)
    bg[FREE] = 1.0
    return bg


def _check_inputs(semantics, grid: GridConfig, mask, scale, opacity):
    # the viewer's checks: the same grid contract (classes 0..17, the grid's shape, 0/1 masks)
    check_occupancy("semantics", semantics, grid)
    if mask is not None:
        check_mask("mask", mask, semantics.shape)
    scale = np.asarray(scale, np.float64)
    if scale.shape != (3,) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
        raise ValueError(f"scale: expected 3 positive finite values (voxel units), got {scale}")
    if not 0.0 < float(opacity) <= 1.0:
        raise ValueError(f"opacity: expected a value in (0, 1], got {opacity}")
    return scale


def voxel_gaussians(semantics: np.ndarray, grid: GridConfig, mask: np.ndarray | None = None,
                    scale=SCALE_VOXELS, opacity: float = HARD_OPACITY,
                    dtype=np.float32) -> VoxelGaussians:
    """One Gaussian per voxel with a class in 0..16 (and ``mask`` set); see the module
    docstring. ``scale`` is sigma in voxel units (x, y, z); ``mask=None`` keeps all."""
    scale = _check_inputs(semantics, grid, mask, scale, opacity)
    keep = semantics != FREE
    if mask is not None:
        keep &= mask.astype(bool)
    index = np.argwhere(keep)                        # C order: the stable tie-break order
    n = index.shape[0]
    lo = np.asarray(grid.range_min, np.float64)
    means = (lo + (index + 0.5) * grid.voxel_size).astype(dtype)
    quats = np.zeros((n, 4), dtype)
    quats[:, 0] = 1.0
    scales = np.broadcast_to((grid.voxel_size * scale).astype(dtype), (n, 3)).copy()
    classes = semantics[keep].astype(np.uint8)
    colors = np.zeros((n, NUM_CHANNELS), dtype)
    colors[np.arange(n), classes] = 1.0
    opacities = np.full(n, opacity, dtype)
    return VoxelGaussians(means, quats, scales, opacities, colors, classes, index.astype(np.int64))
