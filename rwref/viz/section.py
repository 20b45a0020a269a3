"""Side views of class grids: what the ground truth and a prediction look like in height.

    img = side_image(occ, y_band=(45, 55))   # (X, Y, Z) class ids -> RGB (Z, X, 3)

A bird's-eye picture (``bev.py``) shows each column's top voxel, so it cannot tell a
thin surface from a tall block of fog above it. A side view can: for every (x, z)
``side_class`` keeps the class of the first non-free voxel met by a ray along +y,
from the viewer at y = y_lo through y = y_hi - 1 (17 = free if the ray meets none),
i.e. the ego's right side looking left through a band of the grid. A band one voxel
wide is a plain vertical section. ``side_image`` colours it with the Occ3D palette
with z up and the ego's forward direction (+x) to the right: image row r = Z - 1 - z,
column c = x.
"""

from __future__ import annotations

import numpy as np

from ..data.classes import FREE
from ..eval.occupancy_metrics import check_occupancy

from .colors import colorize_semantics

__all__ = ["side_class", "side_image"]


def _check_band(y_band, Y: int) -> tuple:
    if y_band is None:
        return 0, Y
    try:
        lo, hi = (int(v) for v in y_band)
    except (TypeError, ValueError):
        raise ValueError(f"y_band: expected (y_lo, y_hi) integers, got {y_band!r}") from None
    if not 0 <= lo < hi <= Y:
        raise ValueError(f"y_band: need 0 <= y_lo < y_hi <= {Y} (the grid's Y), got ({lo}, {hi})")
    return lo, hi


def side_class(occ: np.ndarray, y_band=None) -> np.ndarray:
    """occ (X, Y, Z) -> (X, Z) uint8: per (x, z), the class of the first non-free voxel
    along +y inside y_band = (y_lo, y_hi) (default: the whole grid), 17 where there is none."""
    check_occupancy("occ", occ)
    if occ.ndim != 3:
        raise ValueError(f"occ: expected (X, Y, Z), got shape {occ.shape}")
    lo, hi = _check_band(y_band, occ.shape[1])
    band = occ[:, lo:hi, :]
    solid = band != FREE
    first = np.argmax(solid, axis=1)                      # (X, Z): first True along y
    cls = np.take_along_axis(band, first[:, None, :], axis=1)[:, 0, :]
    return np.where(solid.any(axis=1), cls, FREE).astype(np.uint8)


def side_image(occ: np.ndarray, y_band=None) -> np.ndarray:
    """occ (X, Y, Z) -> RGB uint8 (Z, X, 3): z up, +x to the right."""
    return colorize_semantics(side_class(occ, y_band).T[::-1].copy())
