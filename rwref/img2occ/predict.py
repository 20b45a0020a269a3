"""Occupancy from a trained Img2Occ: density threshold + semantic argmax, and checkpoints.

    model, meta = load_img2occ("runs/img2occ/checkpoint.npz")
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
from ..nn.checkpoint import load_checkpoint
from .model import Img2Occ, ModelSpec

__all__ = ["MODEL_TAG", "DEFAULT_THRESHOLD", "occupancy_from_volume", "predict_occupancy",
           "load_img2occ"]

MODEL_TAG = "img2occ"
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


def load_img2occ(path, dtype=np.float32):
    """Rebuild a trained model from its checkpoint. Returns (model, meta)."""
    _, _, meta = load_checkpoint(path)
    if meta.get("model") != MODEL_TAG or "spec" not in meta:
        raise ValueError(f"checkpoint {path} is not an Img2Occ checkpoint (model="
                         f"{meta.get('model')!r}); make one with `rwref train img2occ`")
    spec = ModelSpec.from_meta(meta["spec"])
    model = Img2Occ(np.random.default_rng(0), spec, dtype)
    params, _, _ = load_checkpoint(path, dict(model.params))
    for name, value in params.items():
        model.params[name][...] = value
    return model, meta
