"""Occupancy for the tokenizer: every sample's class grid and camera mask, loaded once.

    occs = load_occupancy(root, get_preset("tiny"), "train")
    occs.occ          (S, X, Y, Z) uint8, class ids 0..17 at the preset grid
    occs.mask_camera  (S, X, Y, Z) uint8 (the Occ3D evaluation mask)
    occs.scenes       scene name per sample; occs.tokens sample token per sample
    occs.scene_slices {scene name: slice of its samples, in time order}

The tokenizer needs neither images nor 2D labels, so this reads only the Occ3D
labels (``TinyDataset.occupancy``), down-sampled to the preset grid. A tiny data set
(12 scenes x 40 samples at 100 x 100 x 8) is ~36 MB in memory.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..config import Preset
from ..eval.occupancy_metrics import check_occupancy

__all__ = ["OccupancySet", "load_occupancy", "check_occupancy_set"]


@dataclass
class OccupancySet:
    occ: np.ndarray
    mask_camera: np.ndarray
    scenes: list
    tokens: list

    def __len__(self) -> int:
        return int(self.occ.shape[0])

    @property
    def scene_slices(self) -> dict:
        out, start = {}, 0
        for i in range(1, len(self.scenes) + 1):
            if i == len(self.scenes) or self.scenes[i] != self.scenes[start]:
                out[self.scenes[start]] = slice(start, i)
                start = i
        return out


def check_occupancy_set(where: str, occ: np.ndarray, grid: tuple) -> None:
    """Raise naming ``where`` if ``occ`` (S, X, Y, Z) is not a stack of class grids at ``grid``.

    The shape is the tokenizer's to check; the dtype and the class range are the one
    ``check_occupancy`` (a bad voxel is named by its (sample, x, y, z))."""
    if occ.ndim != 4 or tuple(occ.shape[1:]) != tuple(grid):
        raise ValueError(f"{where}: occupancy grids have shape {tuple(occ.shape[1:])}, the "
                         f"tokenizer expects {tuple(grid)} (X, Y, Z)")
    check_occupancy(f"{where}: occupancy (sample, x, y, z)", occ)


def load_occupancy(root, preset: Preset, split: str) -> OccupancySet:
    """All samples of ``split`` ("train", "val", "test", "all") of the data set at ``root``."""
    from ..data.dataset import TinyDataset

    root = os.fspath(root)
    if not os.path.isdir(root):
        raise FileNotFoundError(f"--data {root}: no such folder (make one with "
                                f"`rwref data synth --preset {preset.name} --out {root}`)")
    ds = TinyDataset(root, preset, split=split)
    if len(ds) == 0:
        raise ValueError(f"{root}: split {split!r} has no samples")
    occ, mask, scenes, tokens = [], [], [], []
    for i, (scene, _, sample) in enumerate(ds.index):
        labels = ds.occupancy(i)
        occ.append(labels.semantics)
        mask.append(labels.mask_camera)
        scenes.append(scene)
        tokens.append(sample.token)
    occ = np.stack(occ)
    check_occupancy_set(f"{root} ({split})", occ, preset.grid.shape)
    return OccupancySet(occ.astype(np.uint8), np.stack(mask).astype(np.uint8), scenes, tokens)
