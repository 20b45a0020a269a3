"""The per-class difference view: which voxels a prediction gets right, adds, or misses.

Counted as in the Occ3D mIoU (``rwref/eval/occupancy_metrics.py``): one confusion matrix
conf[g, p] over the voxels inside the ground truth's mask, free (17) a class like the
others but never a positive. For a voxel with ground truth g and prediction p:

    true positive   g == p != free                    (the diagonal, TP_g)
    false positive  p != free and p != g              (column p off the diagonal, FP_p)
    false negative  g != free and p != g              (row g off the diagonal, FN_g)

so the numbers of drawn voxels are ``sum_c TP_c``, ``sum_c FP_c`` and ``sum_c FN_c`` of
classes 0..16 (``test_difference_counts_are_the_confusion_matrix_sums``). A voxel where
both are occupied with different classes ("car" predicted as "truck") is a false
positive of the predicted class AND a false negative of the true one; it is drawn as two
half-height boxes, the false positive on top and the false negative below, so each
outcome's object holds exactly its voxels and hiding one shows the other.

Outside the mask nothing is drawn: those voxels are not scored.
"""

from __future__ import annotations

import numpy as np

from ..config import GridConfig
from ..data.classes import FREE
from ..eval.occupancy_metrics import check_occupancy

from .voxels import check_mask, instanced_cubes_object

__all__ = ["OUTCOMES", "OUTCOME_COLORS", "difference_codes", "difference_layers",
           "difference_counts", "NONE", "TRUE_POSITIVE", "FALSE_POSITIVE", "FALSE_NEGATIVE",
           "WRONG_CLASS"]

OUTCOMES = ("true_positive", "false_positive", "false_negative")
# Green / red / blue, chosen off the hues of the Occ3D palette's saturated classes (car is
# 203 deg, this blue 232 deg; vegetation 120 deg, this green 155 deg).
OUTCOME_COLORS = {"true_positive": (0, 190, 110), "false_positive": (235, 40, 40),
                  "false_negative": (40, 70, 250)}

# Codes of ``difference_codes``: one uint8 per voxel.
NONE, TRUE_POSITIVE, FALSE_POSITIVE, FALSE_NEGATIVE, WRONG_CLASS = range(5)


def difference_codes(gt: np.ndarray, pred: np.ndarray, grid: GridConfig,
                     mask: np.ndarray | None = None) -> np.ndarray:
    """(X, Y, Z) uint8: NONE (free in both, or outside ``mask``), TRUE_POSITIVE,
    FALSE_POSITIVE (gt free), FALSE_NEGATIVE (pred free), WRONG_CLASS (both occupied,
    classes differ: a false positive and a false negative)."""
    check_occupancy("gt", gt, grid)
    check_occupancy("pred", pred, grid)
    g_occ, p_occ, same = gt != FREE, pred != FREE, gt == pred
    codes = np.full(gt.shape, NONE, dtype=np.uint8)
    codes[g_occ & same] = TRUE_POSITIVE
    codes[p_occ & ~g_occ] = FALSE_POSITIVE
    codes[g_occ & ~p_occ] = FALSE_NEGATIVE
    codes[g_occ & p_occ & ~same] = WRONG_CLASS
    if mask is not None:
        codes[~check_mask("mask", mask, gt.shape)] = NONE
    return codes


def difference_counts(codes: np.ndarray) -> dict:
    """Voxels per outcome; WRONG_CLASS voxels count once as FP and once as FN."""
    n = np.bincount(codes.ravel(), minlength=5)
    return {"true_positive": int(n[TRUE_POSITIVE]),
            "false_positive": int(n[FALSE_POSITIVE] + n[WRONG_CLASS]),
            "false_negative": int(n[FALSE_NEGATIVE] + n[WRONG_CLASS])}


def _centres(grid: GridConfig, sel: np.ndarray) -> np.ndarray:
    ijk = np.stack(np.nonzero(sel), axis=-1).astype(np.float64)
    return np.asarray(grid.range_min, dtype=np.float64) + (ijk + 0.5) * grid.voxel_size


def difference_layers(codes: np.ndarray, grid: GridConfig, name: str = "diff",
                      fill: float = 1.0) -> dict:
    """``{outcome: InstancedMesh JSON}`` for the outcomes present in ``codes``.

    Full cubes for TRUE_POSITIVE, FALSE_POSITIVE, FALSE_NEGATIVE; a WRONG_CLASS voxel adds a
    half-height box to the upper half of the false positives and to the lower half of the
    false negatives.
    """
    if codes.shape != tuple(grid.shape) or codes.dtype != np.uint8 or \
            (codes.size and codes.max() > WRONG_CLASS):
        raise ValueError(f"codes: expected ({', '.join(map(str, grid.shape))}) uint8 "
                         f"difference codes 0..{WRONG_CLASS}, got {codes.shape} {codes.dtype}")
    if not 0 < fill <= 1:
        raise ValueError(f"fill: expected a value in (0, 1], got {fill}")
    size = fill * grid.voxel_size
    quarter = np.array([0.0, 0.0, grid.voxel_size / 4])
    half = np.array([1.0, 1.0, 0.5])
    layers = {}
    for outcome, code, shift in (("true_positive", TRUE_POSITIVE, 0),
                                 ("false_positive", FALSE_POSITIVE, +1),
                                 ("false_negative", FALSE_NEGATIVE, -1)):
        full = _centres(grid, codes == code)
        split = _centres(grid, codes == WRONG_CLASS if code != TRUE_POSITIVE else codes < 0)
        if len(full) + len(split) == 0:
            continue
        pos = np.concatenate([full, split + shift * quarter])
        scales = np.concatenate([np.ones_like(full), np.broadcast_to(half, split.shape)])
        rgb = np.broadcast_to(np.asarray(OUTCOME_COLORS[outcome], np.float64) / 255.0, pos.shape)
        layers[outcome] = instanced_cubes_object(pos, rgb, size, name=f"{name}/{outcome}",
                                                 scales=scales if len(split) else None)
    return layers
