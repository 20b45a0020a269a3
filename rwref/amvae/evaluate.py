"""Reconstruction quality of a tokenizer on a split (the paper's Table 6 metric).

Both conventions of DESIGN.md §4, on o^ = decode(quantise(encode(o))) against o:

* Occ3D mIoU: one confusion matrix over all samples inside ``mask_camera``,
  nanmean of the IoU of classes 0..16 (``rwref.eval.occupancy_metrics.occ3d_miou``).
* OccWorld mIoU / IoU: dataset-level counts without a mask over classes 0..16 (the
  default of ``ForecastCounter``, as in OccWorld's released config; an absent class
  scores 1), and the binary occupied/free IoU (``ForecastCounter`` with a single "step").

Also the codebook usage of the split's tokens (perplexity, dead codes per codebook).
"""

from __future__ import annotations

import numpy as np

from ..eval.occupancy_metrics import ConfusionMatrix, ForecastCounter, occ3d_miou

from .codebooks import codebook_stats
from .data import OccupancySet
from .model import SceneTokenizer

__all__ = ["evaluate_reconstruction"]


def evaluate_reconstruction(model: SceneTokenizer, data: OccupancySet, batch: int = 4) -> dict:
    """Metrics dict: miou_occ3d, iou_per_class (18), miou_occworld, iou_occworld, usage."""
    if tuple(data.occ.shape[1:]) != model.cfg.grid:
        raise ValueError(f"evaluation grids {tuple(data.occ.shape[1:])} do not match the "
                         f"tokenizer's grid {model.cfg.grid}")
    conf = ConfusionMatrix()
    counter = ForecastCounter(1)
    tokens = []
    for i in range(0, len(data), batch):
        gt = data.occ[i:i + batch]
        pred, idx = model.reconstruct(gt)
        conf.update(gt, pred, data.mask_camera[i:i + batch])
        counter.update(0, gt, pred)
        tokens.append(idx)
    miou, ious = occ3d_miou(conf.conf)
    return {"variant": model.variant.name, "samples": len(data),
            "miou_occ3d": miou, "iou_per_class": [float(v) for v in ious],
            "miou_occworld": float(counter.miou()[0]), "iou_occworld": float(counter.iou()[0]),
            "codebook_usage": codebook_stats(model, np.concatenate(tokens))}
