"""Occupancy metrics in the two conventions the literature uses (DESIGN.md §4).

**Occ3D mIoU** (Table 1, the Img2Occ and tokenizer evaluations). One 18 x 18
confusion matrix accumulated over *all* samples, restricted to ``mask_camera``:

    IoU_c = TP_c / (TP_c + FP_c + FN_c),   mIoU = nanmean_{c = 0..16} IoU_c

A class that appears neither in the ground truth nor in the prediction has
0 / 0 = NaN and is left out of the mean; free (17) is never averaged.

**OccWorld forecasting mIoU / IoU** (Table 2). Per future step t, dataset-level
counts over the voxels that count (every voxel by default: no mask):

    seen_c = #(gt == c), positive_c = #(pred == c), correct_c = #(gt == c and pred == c)
    IoU_c  = correct_c / (seen_c + positive_c - correct_c), and 1 if seen_c == 0
    mIoU_t = mean_{c in K} IoU_c
    IoU_t  = the same for the binary occupied (class != 17) / free split

Its switches (``ForecastCounter``), defaults = OccWorld's released code:

* ``classes``: the averaged set K. ``"0-16"`` (default): OccWorld's config passes
  ``unique_label = [0, ..., 16]`` to its ``multi_step_MeanIou``, so "others" (0) is
  averaged, K has 17 classes. ``"1-16"``: the 16 classes without "others" (rwref's
  earlier reading; results written before the switch existed use it).
* ``count_free``: add free (17) to K. Off by default (OccWorld never averages it).
* ``mask``: ``"none"`` (default, OccWorld: every voxel) or ``"camera"`` (only the
  voxels of ``mask_camera``, as Occ3D restricts its evaluation).

The absent-class rule (IoU_c = 1 when seen_c == 0, even if c is predicted) is
OccWorld's and is kept under every switch. The "1s / 2s / 3s" columns are the single
future frames at those times (steps 2, 4, 6 at 2 Hz); "Avg." is their mean.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import GridConfig
from ..data.classes import FREE, NUM_OCC3D_CLASSES

__all__ = ["ConfusionMatrix", "iou_from_confusion", "occ3d_miou", "geometry_iou", "ForecastCounter",
           "check_occupancy", "FORECAST_CLASS_SETS", "FORECAST_MASKS", "describe_forecast"]

# The averaged class sets of the OccWorld-style counter, by name (module docstring).
FORECAST_CLASS_SETS = {"0-16": tuple(range(0, FREE)), "1-16": tuple(range(1, FREE))}
FORECAST_MASKS = ("none", "camera")


def check_occupancy(name: str, occ, shape: tuple | GridConfig | None = None) -> np.ndarray:
    """Validate a class grid: an integer NumPy array of Occ3D class ids 0..17 (17 = free).

    ``shape`` (optional) is the shape it must have: a tuple, or a ``GridConfig`` (then its
    (X, Y, Z), and the message names the voxel size). Every message starts with ``name``.
    Returns ``occ`` unchanged.
    """
    if not isinstance(occ, np.ndarray):
        raise TypeError(f"{name}: expected a numpy array, got {type(occ).__name__}")
    if occ.dtype.kind not in "iu":
        raise TypeError(f"{name}: expected integer class ids (uint8), got dtype {occ.dtype}")
    if shape is not None:
        grid = shape if isinstance(shape, GridConfig) else None
        want = tuple(grid.shape) if grid is not None else tuple(shape)
        if occ.shape != want:
            what = (f"(X, Y, Z) = {want} for a grid of {grid.voxel_size} m voxels"
                    if grid is not None else f"{want}")
            raise ValueError(f"{name}: expected shape {what}, got {occ.shape}")
    if occ.size and (occ.min() < 0 or occ.max() >= NUM_OCC3D_CLASSES):
        bad = np.argwhere((occ < 0) | (occ >= NUM_OCC3D_CLASSES))[0]
        raise ValueError(f"{name}: class ids must lie in [0, {NUM_OCC3D_CLASSES - 1}] "
                         f"({FREE} = free), got label {occ[tuple(bad)]} at "
                         f"{tuple(int(i) for i in bad)} (range [{occ.min()}, {occ.max()}])")
    return occ


@dataclass
class ConfusionMatrix:
    """conf[g, p] counts voxels with ground truth g predicted as p."""
    num_classes: int = NUM_OCC3D_CLASSES
    conf: np.ndarray = field(default=None)

    def __post_init__(self):
        if self.conf is None:
            self.conf = np.zeros((self.num_classes, self.num_classes), dtype=np.int64)

    def update(self, gt: np.ndarray, pred: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Add one sample. ``mask`` (same shape, bool/0-1) selects the voxels that count."""
        check_occupancy("gt", gt)
        check_occupancy("pred", pred, gt.shape)
        if mask is not None:
            if mask.shape != gt.shape:
                raise ValueError(f"mask: shape {mask.shape} != gt shape {gt.shape}")
            keep = mask.astype(bool)
            gt, pred = gt[keep], pred[keep]
        idx = gt.astype(np.int64).ravel() * self.num_classes + pred.astype(np.int64).ravel()
        self.conf += np.bincount(idx, minlength=self.num_classes ** 2).reshape(
            self.num_classes, self.num_classes)


def iou_from_confusion(conf: np.ndarray) -> np.ndarray:
    """Per-class IoU = TP / (TP + FP + FN); NaN where the denominator is 0."""
    tp = np.diag(conf).astype(np.float64)
    denom = conf.sum(0) + conf.sum(1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(denom > 0, tp / np.maximum(denom, 1), np.nan)


def occ3d_miou(conf: np.ndarray) -> tuple[float, np.ndarray]:
    """(mIoU over classes 0..16 with nanmean, per-class IoU of all 18 classes)."""
    ious = iou_from_confusion(conf)
    valid = ious[:FREE]
    miou = float(np.nanmean(valid)) if np.isfinite(valid).any() else float("nan")
    return miou, ious


def geometry_iou(conf: np.ndarray, empty: float = float("nan")) -> float:
    """Occupied-or-free IoU of an 18x18 confusion matrix (rows GT, columns prediction):
    classes 0..16 count as occupied, 17 (free) as not, so TP / (TP + FP + FN) =
    conf[:17, :17] / (conf[:17].sum() + conf[:, :17].sum() - conf[:17, :17]). ``empty`` is
    returned when neither grid has an occupied voxel."""
    tp = conf[:FREE, :FREE].sum()
    denom = conf[:FREE].sum() + conf[:, :FREE].sum() - tp
    return float(tp / denom) if denom else float(empty)


def describe_forecast(convention: dict) -> str:
    """A table title's words for a ``ForecastCounter.convention`` dict."""
    lo, hi = convention["classes"].split("-")
    mask = "no mask" if convention["mask"] == "none" else "inside mask_camera"
    free = ", free averaged too" if convention.get("count_free") else ", free not averaged"
    return f"{mask}, classes {lo}..{hi}{free}, absent class = 1"


class ForecastCounter:
    """OccWorld-style dataset-level counts, one set per future step.

    ``classes`` ("0-16" or "1-16"), ``count_free`` and ``mask`` ("none" or "camera")
    are the named switches of the module docstring; the defaults are OccWorld's.
    """

    def __init__(self, steps: int, classes: str = "0-16", count_free: bool = False,
                 mask: str = "none"):
        if classes not in FORECAST_CLASS_SETS:
            raise ValueError(f"classes must be one of {sorted(FORECAST_CLASS_SETS)}, got {classes!r}")
        if mask not in FORECAST_MASKS:
            raise ValueError(f"mask must be one of {FORECAST_MASKS}, got {mask!r}")
        self.steps = steps
        self.convention = {"classes": classes, "count_free": bool(count_free), "mask": mask}
        self.classes = FORECAST_CLASS_SETS[classes] + ((FREE,) if count_free else ())
        n = len(self.classes)
        self.seen = np.zeros((steps, n), np.int64)
        self.positive = np.zeros((steps, n), np.int64)
        self.correct = np.zeros((steps, n), np.int64)
        self.bin_seen = np.zeros(steps, np.int64)
        self.bin_positive = np.zeros(steps, np.int64)
        self.bin_correct = np.zeros(steps, np.int64)

    def update(self, step: int, gt: np.ndarray, pred: np.ndarray,
               mask_camera: np.ndarray | None = None) -> None:
        """Add one sample at future ``step``. ``mask_camera`` is read only under the
        ``mask="camera"`` convention (and required there); ``"none"`` counts every voxel."""
        if not 0 <= step < self.steps:
            raise ValueError(f"step {step} outside 0..{self.steps - 1}")
        check_occupancy("gt", gt)
        check_occupancy("pred", pred, gt.shape)
        if self.convention["mask"] == "camera":
            if mask_camera is None:
                raise ValueError("the mask='camera' convention needs mask_camera")
            if mask_camera.shape != gt.shape:
                raise ValueError(f"mask_camera: shape {mask_camera.shape} != gt shape {gt.shape}")
            keep = mask_camera.astype(bool)
            gt, pred = gt[keep], pred[keep]
        g, p = gt.ravel().astype(np.int64), pred.ravel().astype(np.int64)
        seen = np.bincount(g, minlength=NUM_OCC3D_CLASSES)
        positive = np.bincount(p, minlength=NUM_OCC3D_CLASSES)
        correct = np.bincount(g[g == p], minlength=NUM_OCC3D_CLASSES)
        cls = list(self.classes)
        self.seen[step] += seen[cls]
        self.positive[step] += positive[cls]
        self.correct[step] += correct[cls]
        go, po = g != FREE, p != FREE
        self.bin_seen[step] += int(go.sum())
        self.bin_positive[step] += int(po.sum())
        self.bin_correct[step] += int((go & po).sum())

    @staticmethod
    def _iou(seen, positive, correct):
        denom = seen + positive - correct
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(seen == 0, 1.0, correct / np.maximum(denom, 1))

    def per_class_iou(self) -> np.ndarray:
        """(steps, len(self.classes)) IoU of the averaged classes, in the order of
        ``self.classes``; a class absent from the ground truth scores 1 (OccWorld)."""
        return self._iou(self.seen, self.positive, self.correct)

    def miou(self) -> np.ndarray:
        """(steps,) semantic mIoU per future step."""
        return self.per_class_iou().mean(axis=1)

    def iou(self) -> np.ndarray:
        """(steps,) binary occupied/free IoU per future step."""
        return self._iou(self.bin_seen, self.bin_positive, self.bin_correct)
