"""The ego car: a route over the road grid with turns, stops and speed changes.

So that forecasting and planning are not trivial, every ego route
* turns (left or right) at the first intersection it reaches,
* stops at the stop line of the first or second intersection (and sometimes a
  third) and waits 1.5-3.5 s,
* changes its cruise speed every 4-7 s (targets 4-12 m/s) and slows down for
  turns (lateral acceleration <= 2 m/s^2);
and some scenes start from standstill.

Poses: the ego frame is x forward, y left, z up, with its origin on the ground
below the rear axle, which is the point that follows the lane centre. The
ego never pitches or rolls (the town is flat), so ego_to_global is a yaw
rotation plus a translation with z = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import pmath
from .layout import TownGeometry
from .path import DIRS, Path, grid_route
from .speed import SpeedProfile, simulate_speed

__all__ = ["EgoTrack", "plan_ego", "pose_matrix", "EGO_FOOTPRINT"]

# Bird's-eye footprint used to keep agents clear of the ego: (length, width, centre ahead of
# the rear axle). A little larger than nuScenes' Renault Zoe (4.08 m x 1.73 m).
EGO_FOOTPRINT = (5.2, 2.2, 1.3)


def pose_matrix(x: float, y: float, yaw: float) -> np.ndarray:
    """4x4 rigid transform: rotation yaw about z, translation (x, y, 0)."""
    c, s = pmath.cos(yaw), pmath.sin(yaw)
    return np.array([[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


@dataclass
class EgoTrack:
    path: Path
    profile: SpeedProfile
    nodes: list                 # [RouteNode]
    start_node: tuple
    start_dir: int
    stops: list                 # [(s_stop, dwell)]

    def state(self, times):
        """Position (M, 2), yaw (M,) and speed (M,) at the given times (s)."""
        s, v = self.profile.at(times)
        xy, yaw = self.path.at(s)
        return xy, yaw, v

    def ego_to_global(self, t: float) -> np.ndarray:
        xy, yaw, _ = self.state([t])
        return pose_matrix(xy[0, 0], xy[0, 1], yaw[0])


def plan_ego(geometry: TownGeometry, rng: np.random.Generator, duration: float) -> EgoTrack:
    """Draw an ego route and speed profile lasting ``duration`` seconds."""
    n = geometry.n_blocks
    start = tuple(int(v) for v in rng.integers(2, n - 1, size=2))
    legal = [d for d in range(4) if np.all(np.array(start) + DIRS[d].astype(int) >= 1)
             and np.all(np.array(start) + DIRS[d].astype(int) <= n - 1)]
    start_dir = int(rng.choice(legal))
    frac = rng.uniform(0.3, 0.7)
    path, nodes = grid_route(geometry, rng, start, start_dir, frac, num_nodes=6,
                             offset=geometry.drive_offset, radius_right=5.0, radius_left=9.0,
                             forced_turns={1: "turn"}, margin=1)
    # Drive the route from its first corner (the start point).
    v0 = 0.0 if rng.random() < 0.15 else rng.uniform(5.0, 10.0)
    first_stop = 1 if rng.random() < 0.6 else 2
    if nodes[0].s_stop < v0 ** 2 / (2 * 2.0) + 3.0:
        first_stop = 2              # too close to brake comfortably: stop at the next one
    stop_nodes = [first_stop] + ([3] if rng.random() < 0.3 else [])
    stops = [(nodes[k - 1].s_stop, rng.uniform(1.5, 3.5)) for k in stop_nodes]
    cruise, t = [(0.0, rng.uniform(6.0, 11.0))], 0.0
    while t < duration:
        t += rng.uniform(4.0, 7.0)
        cruise.append((t, rng.uniform(4.0, 12.0)))
    profile = simulate_speed(path, duration, v0, cruise, stops)
    if profile.s[-1] > path.length - 5.0:
        raise RuntimeError("ego route too short for the scene duration")   # cannot happen: 6 nodes
    return EgoTrack(path, profile, nodes, start, start_dir, stops)
