"""The air mask of the AM-VAE (Eq. 11-13), as read in DESIGN.md §5.

o is a class grid with values 0..17, where 17 (free) is air and M = {0..16}.

    Eq. 11   I_M(o) = 1 if o in M else 0                  (non-air indicator)
    Eq. 12   o'_Air   = 1 - I_M(o)                         (binary air volume, 1 = air)
             o'_N-Air = o where I_M(o) = 1, FREE elsewhere (the class grid with air
                        voxels given the air class)
    Eq. 13   mask = (o^_Air != 0), i.e. the air head predicts air
             o^   = FREE where mask, argmax of the non-air head elsewhere

Note: under this reading o'_N-Air equals o itself (air voxels already carry the
air class), so what separates the two passes is their targets, heads and
codebooks, not their inputs' values (see docs/paper-notes.md).
These are not differentiable (integer grids); the losses act on each head's
logits against its own target.
"""

from __future__ import annotations

import numpy as np

from ..data.classes import FREE, NUM_OCC3D_CLASSES

__all__ = ["non_air_indicator", "split_air", "merge_air"]


def _check_grid(name: str, o: np.ndarray) -> None:
    if not isinstance(o, np.ndarray) or o.dtype.kind not in "iu":
        raise TypeError(f"{name}: expected an integer class grid, got "
                        f"{getattr(o, 'dtype', type(o).__name__)}")
    if o.size and (int(o.min()) < 0 or int(o.max()) >= NUM_OCC3D_CLASSES):
        bad = np.argwhere((o < 0) | (o >= NUM_OCC3D_CLASSES))[0]
        raise ValueError(f"{name}: label {o[tuple(bad)]} at {tuple(int(i) for i in bad)} is "
                         f"outside 0..{NUM_OCC3D_CLASSES - 1}")


def non_air_indicator(o: np.ndarray) -> np.ndarray:
    """Eq. 11: I_M(o), uint8, 1 on classes 0..16."""
    _check_grid("o", o)
    return (o != FREE).astype(np.uint8)


def split_air(o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 12: (o'_Air in {0, 1}, o'_N-Air in 0..17), both uint8 of o's shape."""
    indicator = non_air_indicator(o)
    o_air = (1 - indicator).astype(np.uint8)
    o_nair = np.where(indicator == 1, o, FREE).astype(np.uint8)
    return o_air, o_nair


def merge_air(air_logits: np.ndarray, nair_logits: np.ndarray, class_axis: int = 1,
              non_air_only: bool = False) -> np.ndarray:
    """Eq. 13: the merged class grid from the two heads' logits.

    air_logits (B, 2, ...) with channel 1 = "air"; nair_logits (B, 18, ...).
    ``non_air_only``: where the mask says "not air", take the argmax over classes
    0..16 only (for a non-air head trained on non-air voxels alone, whose air logit
    is never scored); by default the argmax is over all 18, as DESIGN.md §5 reads it.
    """
    if air_logits.shape[class_axis] != 2:
        raise ValueError(f"air_logits: class axis {class_axis} has size "
                         f"{air_logits.shape[class_axis]}, expected 2 (not-air, air)")
    if nair_logits.shape[class_axis] != NUM_OCC3D_CLASSES:
        raise ValueError(f"nair_logits: class axis has size {nair_logits.shape[class_axis]}, "
                         f"expected {NUM_OCC3D_CLASSES}")
    air_pred = np.argmax(air_logits, axis=class_axis)          # o^_Air, 1 = air
    expected = tuple(np.delete(np.array(nair_logits.shape), class_axis))
    if air_pred.shape != expected:
        raise ValueError(f"air_logits {air_logits.shape} and nair_logits {nair_logits.shape} "
                         "disagree outside the class axis")
    mask = air_pred != 0
    if non_air_only:
        nair_logits = np.delete(nair_logits, FREE, axis=class_axis)   # FREE is the last class
    nair_pred = np.argmax(nair_logits, axis=class_axis)
    return np.where(mask, FREE, nair_pred).astype(np.uint8)
