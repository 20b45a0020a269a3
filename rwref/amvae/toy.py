"""A small hand-made street scene as a class grid, for reference cases and unit tests.

    occ = toy_scene(np.random.default_rng(0), (16, 16, 4))      # (X, Y, Z) uint8, 0..17

Layout (x forward, y left, z up, as the Occ3D grid): the bottom layer is road
(driveable surface, 11) with a sidewalk (13) strip on each side and terrain (14)
patches; a building (manmade, 15) stands on one sidewalk, a tree (vegetation, 16)
on the other, one or two cars (4) sit on the road, a barrier (1) and a traffic cone (8)
at random places; everything else is free (17). Positions come from ``rng``.
Real scenes come from ``rwref data synth``; this is only a deterministic input that
looks like occupancy (mostly air, a ground layer, a few objects).
"""

from __future__ import annotations

import numpy as np

from ..data.classes import FREE

__all__ = ["toy_scene"]


def toy_scene(rng: np.random.Generator, shape: tuple = (16, 16, 4)) -> np.ndarray:
    X, Y, Z = shape
    if X < 8 or Y < 8 or Z < 2:
        raise ValueError(f"toy_scene: shape {shape} is too small (need X, Y >= 8 and Z >= 2)")
    occ = np.full(shape, FREE, np.uint8)
    side = max(Y // 5, 1)
    occ[:, :, 0] = 11                                    # road
    occ[:, :side, 0] = 13                                # sidewalks
    occ[:, Y - side:, 0] = 13
    for _ in range(2):                                   # terrain patches on the sidewalks
        x0 = int(rng.integers(0, X - 3))
        occ[x0:x0 + 3, :side, 0] = 14
    bx = int(rng.integers(0, X - X // 3))                # building, full height
    occ[bx:bx + X // 3, :side, 1:] = 15
    tx = int(rng.integers(1, X - 2))                     # tree: trunk + crown
    occ[tx, Y - side, 1:Z - 1] = 16
    occ[max(tx - 1, 0):tx + 2, Y - side - 1:Y, Z - 1] = 16
    for _ in range(int(rng.integers(1, 3))):             # cars on the road
        cx = int(rng.integers(0, X - 4))
        cy = int(rng.integers(side, Y - side - 2))
        occ[cx:cx + 4, cy:cy + 2, 1:min(3, Z)] = 4
    occ[int(rng.integers(0, X)), side, 1] = 1            # barrier
    occ[int(rng.integers(0, X)), Y - side - 1, 1] = 8    # traffic cone
    return occ
