"""Bird's-eye pictures of class grids (for notebooks and reports; not differentiable).

    img = bev_image(occ)          # (X, Y, Z) class ids -> RGB (X, Y, 3), map orientation

``bev_top_class`` keeps, for every column (x, y), the class of its highest non-free
voxel (17 = free when the whole column is air): what a camera looking straight down
would see. ``bev_image`` colours it with the Occ3D palette and orients it as a map
seen from above with the ego's forward direction (+x) up and its left (+y) to the
left: image row r = X - 1 - x, column c = Y - 1 - y.
"""

from __future__ import annotations

import numpy as np

from ..data.classes import FREE
from ..eval.occupancy_metrics import check_occupancy

from .colors import colorize_semantics

__all__ = ["bev_top_class", "bev_image"]


def bev_top_class(occ: np.ndarray) -> np.ndarray:
    """occ (X, Y, Z) -> (X, Y) uint8: the class of the top-most non-free voxel per column."""
    check_occupancy("occ", occ)
    if occ.ndim != 3:
        raise ValueError(f"occ: expected (X, Y, Z), got shape {occ.shape}")
    solid = occ != FREE
    Z = occ.shape[2]
    # index of the highest solid voxel: the last True along z (argmax on the reversed axis)
    top = Z - 1 - np.argmax(solid[:, :, ::-1], axis=2)
    cls = np.take_along_axis(occ, top[..., None], axis=2)[..., 0]
    return np.where(solid.any(axis=2), cls, FREE).astype(np.uint8)


def bev_image(occ: np.ndarray) -> np.ndarray:
    """occ (X, Y, Z) -> RGB uint8 (X, Y, 3) in map orientation (+x up, +y left)."""
    return colorize_semantics(bev_top_class(occ)[::-1, ::-1].copy())
