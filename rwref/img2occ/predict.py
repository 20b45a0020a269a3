"""Occupancy from a trained Img2Occ: density threshold + semantic argmax.

    model, meta = load_img2occ("runs/img2occ/checkpoint.npz")   # run_files.py
    pred = predict_occupancy(model, inputs, threshold=0.5)    # (X, Y, Z) uint8, 17 = free

Rule (the paper: "using the well-trained checkpoint, we generate 3D occupancy
labels"; our reading, docs/paper-notes.md): a voxel is occupied when its
view-independent opacity sigmoid(density_logit) exceeds ``threshold``; an
occupied voxel takes argmax over the 17 semantic logits (classes 0..16);
everything else is free (17). The per-camera MLP term of the opacity is left
out: it is a view-dependent rendering correction, and labels must not depend
on a camera. Voxels no camera sees are free as well.
"""

from __future__ import annotations

import numpy as np

from ..data.classes import FREE
from ..nn.activations import stable_sigmoid
from .model import Img2Occ
# The checkpoint's loader and tag live in run_files.py; they are importable from here too.
from .run_files import MODEL_TAG, load_img2occ

__all__ = ["MODEL_TAG", "DEFAULT_THRESHOLD", "occupancy_from_volume", "predict_occupancy",
           "load_img2occ"]

DEFAULT_THRESHOLD = 0.5


def occupancy_from_volume(density_logit: np.ndarray, sem_logits: np.ndarray, count: np.ndarray,
                          threshold: float = DEFAULT_THRESHOLD) -> np.ndarray:
    """(X,Y,Z), (17,X,Y,Z), (X,Y,Z) -> (X,Y,Z) uint8 class grid (see module docstring)."""
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"threshold: expected a probability in (0, 1), got {threshold}")
    occupied = (stable_sigmoid(density_logit) > threshold) & (count > 0)
    sem = np.argmax(sem_logits, axis=0)
    return np.where(occupied, sem, FREE).astype(np.uint8)


def predict_occupancy(model: Img2Occ, inputs, threshold: float = DEFAULT_THRESHOLD):
    """-> (class grid (X, Y, Z) uint8, VolumeOutputs). No rendering needed."""
    vout, _ = model.volume_forward(inputs)
    return occupancy_from_volume(vout.density_logit, vout.sem_logits, vout.count,
                                 threshold), vout

