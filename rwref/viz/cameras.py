"""Camera presets of the occupancy viewer: ``overview``, ``bev`` (bird's-eye) and ``chase``.

A preset is a camera position and the point it looks at (the orbit controls' target),
both in meshcat's world frame: z up, ego metres, panels side by side along y and the row
centred on the origin (``scene.py``).

* ``overview``: behind and well above the row, looking at the origin; far enough back to
  see every panel (the viewer's default).
* ``bev``: straight down over the middle of the row, high enough that the whole row fits,
  forward (+x) at the top of the screen and the first panel on the left.
* ``chase``: behind and above the ego, 25 degrees down, looking forward at a point a
  quarter of the grid ahead. With several panels the camera sits behind the middle of the
  row and backs off until the whole row, measured across at the egos, fits the view
  (closer to the camera the row is wider on screen, so the rear corners may be cut).

Fitting assumes meshcat's 75 degree vertical field of view and a window at least 4:3
wide; a narrower window crops the sides.

How a preset reaches the viewer: the position is sent as ``set_property`` on meshcat's
camera, which any meshcat page understands. The target is not a scene property (it
belongs to the page's OrbitControls, which look at the origin), so it travels in the
scene's ``userData`` and rwref's page script (``legend.py``) sets ``controls.target``.
On a stock meshcat page the camera starts at the preset's position looking at the origin.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import GridConfig

__all__ = ["CAMERA_PRESETS", "camera_presets", "FOV_Y_DEG", "MIN_ASPECT"]

CAMERA_PRESETS = ("overview", "bev", "chase")
FOV_Y_DEG = 75.0        # meshcat's default PerspectiveCamera(75, ...)
MIN_ASPECT = 4.0 / 3.0
CHASE_ELEVATION_DEG = 25.0


def _fit_distance(half_width: float, half_height: float) -> float:
    """Distance at which a centred rectangle of these half extents fills the view."""
    ty = math.tan(math.radians(FOV_Y_DEG) / 2)
    return max(half_width / (ty * MIN_ASPECT), half_height / ty)


def camera_presets(grid: GridConfig, num_panels: int, margin: float) -> dict:
    """``{name: (position (3,), target (3,))}`` for a row of ``num_panels`` grids."""
    lo, hi = np.asarray(grid.range_min, float), np.asarray(grid.range_max, float)
    length = hi[0] - lo[0]
    n = max(1, int(num_panels))
    width = (hi[1] - lo[1]) * n + margin * (n - 1)
    xc, ground = (lo[0] + hi[0]) / 2, lo[2]

    reach = max(length, 0.8 * width)
    overview = (np.array([xc - 0.7 * reach, 0.0, 0.6 * reach]), np.zeros(3))

    height = 1.08 * _fit_distance(width / 2, length / 2) + (hi[2] - lo[2])
    # A hair behind the vertical: straight above, the orbit controls could not tell which
    # way is forward; this way +x is the top of the screen.
    bev = (np.array([xc - 1e-3 * height, 0.0, ground + height]), np.array([xc, 0.0, ground]))

    target = np.array([xc + 0.25 * length, 0.0, ground])
    e = math.radians(CHASE_ELEVATION_DEG)
    # Depth of the ego line (x = xc) seen from the camera is dist - 0.25 * length * cos(e).
    dist = max(0.6 * length, 1.05 * _fit_distance(width / 2, 0.0) + 0.25 * length * math.cos(e))
    chase = (target + dist * np.array([-math.cos(e), 0.0, math.sin(e)]), target)
    return {"overview": overview, "bev": bev, "chase": chase}
