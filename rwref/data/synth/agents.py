"""Annotated agents: parked and moving vehicles, cyclists, pedestrians, static objects.

Everything is spawned near the ego route so that it shows up in the sensors:
* along the curbs of nearby road segments: rows of parked cars (some trucks,
  motorcycles and trailers), or a work zone of traffic cones and barriers;
* in nearby parking lots: cars in the bays; in construction sites: barriers
  along the fence line, cones, construction vehicles and a trailer;
* on nearby sidewalks: bins (pushable_pullable), bicycle racks with parked
  bicycles, and pedestrians walking around the block (or standing);
* on the roads: cars, trucks, buses and motorcycles in the driving lanes and
  cyclists in the bike lane, each on its own random route (``path.grid_route``)
  with its own cruise speed (``speed.simulate_speed``).
So that every Occ3D class shows up in every scene, a bus, a truck, a
motorcycle and two cyclists are placed first, each so that it passes within
``NEAR`` of the ego; a bus, truck, trailer or construction vehicle still
missing near the ego is then parked at a curb the ego drives past.
Headings follow the motion: the yaw is the path tangent, so it turns smoothly
through the fillet arcs. A candidate whose bird's-eye box (inflated by
``MARGIN``) overlaps the ego or an accepted agent at any of the times
0, 0.25, ..., duration is rejected, so nobody drives through anybody.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import pmath
from .ego import EGO_FOOTPRINT
from .layout import Town
from .path import DIRS, Path, closed_loop_path, grid_route
from .primitives import PrimitiveBuilder
from .shapes import Appearance, add_agent_shape, draw_appearance, draw_size
from .speed import SpeedProfile, simulate_speed

__all__ = ["AgentTrack", "spawn_agents", "agents_at", "boxes_overlap_bev", "MARGIN"]

MARGIN = 0.15          # footprint inflation (m) for the overlap rejection
CHECK_DT = 0.25        # s between overlap checks
NEAR = 30.0            # m: the rarer classes are placed so they pass at least this close to the ego


@dataclass
class AgentTrack:
    instance_id: int
    category: str
    size: np.ndarray             # (3,) w, l, h
    look: Appearance
    ridden: bool = False
    xy: tuple = (0.0, 0.0)       # static pose (when path is None)
    yaw: float = 0.0
    path: Path | None = None
    profile: SpeedProfile | None = None

    def sample(self, times):
        """Centre xy (M, 2), yaw (M,) and velocity (M, 2) at the given times."""
        times = np.atleast_1d(np.asarray(times, dtype=np.float64))
        if self.path is None:
            xy = np.tile(np.asarray(self.xy, dtype=np.float64), (len(times), 1))
            return xy, np.full(len(times), float(self.yaw)), np.zeros((len(times), 2))
        s, v = self.profile.at(times)
        xy, yaw = self.path.at(s)
        return xy, yaw, v[:, None] * np.stack([pmath.cos(yaw), pmath.sin(yaw)], axis=1)


def boxes_overlap_bev(c1, yaw1, half1, c2, yaw2, half2) -> np.ndarray:
    """Do bird's-eye rectangles overlap? Separating-axis test, vectorised over M.

    c (M, 2) centres, yaw (M,), half (2,) = (half length, half width). The two
    rectangles are disjoint iff some edge normal of either one separates them.
    """
    d = c2 - c1
    u1 = np.stack([pmath.cos(yaw1), pmath.sin(yaw1)], -1)
    u2 = np.stack([pmath.cos(yaw2), pmath.sin(yaw2)], -1)
    axes1 = (u1, np.stack([-u1[:, 1], u1[:, 0]], -1))
    axes2 = (u2, np.stack([-u2[:, 1], u2[:, 0]], -1))
    separated = np.zeros(len(d), dtype=bool)
    for axis in axes1 + axes2:
        r1 = sum(h * np.abs((a * axis).sum(-1)) for h, a in zip(half1, axes1))
        r2 = sum(h * np.abs((a * axis).sum(-1)) for h, a in zip(half2, axes2))
        separated |= np.abs((d * axis).sum(-1)) > r1 + r2
    return ~separated


class _Occupancy:
    """Footprints of everything accepted so far, sampled at the check times."""

    def __init__(self, times):
        self.times = times
        self.items = []                       # (xy (M, 2), yaw (M,), half (2,), radius)

    def add(self, xy, yaw, half):
        self.items.append((xy, yaw, np.asarray(half), float(pmath.hypot(*half))))

    def collides(self, xy, yaw, half) -> bool:
        half = np.asarray(half)
        radius = float(pmath.hypot(*half))
        for oxy, oyaw, ohalf, orad in self.items:
            near = pmath.hypot(*(oxy - xy).T) <= radius + orad
            if near.any() and boxes_overlap_bev(xy[near], yaw[near], half, oxy[near], oyaw[near],
                                                ohalf).any():
                return True
        return False


def _footprint_half(size):
    return (0.5 * size[1] + MARGIN, 0.5 * size[0] + MARGIN)


def spawn_agents(town: Town, ego, rng: np.random.Generator, duration: float) -> list:
    """Agents for one scene, as ``AgentTrack`` s with instance ids 0, 1, ...

    The order matters (earlier agents win the overlap test): first the rarer
    vehicle classes, placed so that they pass within ``NEAR`` of the ego; then
    the curbs, lots and sites; then sidewalks and pedestrians; then more traffic.
    """
    sp = _Spawner(town, ego, rng, duration)
    for category, tries in (("vehicle.bus.rigid", 24), ("vehicle.truck", 12),
                            ("vehicle.motorcycle", 8), ("vehicle.bicycle", 8), ("vehicle.bicycle", 8)):
        for _ in range(tries):
            if sp.mover(category, near=NEAR):
                break
    for category in ("vehicle.bus.rigid", "vehicle.truck", "vehicle.trailer", "vehicle.construction"):
        if not sp.seen_near(category):
            sp.park_near(category)
    sp.curbs()
    sp.lots_and_sites()
    sp.sidewalks()
    sp.pedestrians()
    movers = sum(a.path is not None and a.category.startswith("vehicle") for a in sp.agents)
    for _ in range(30):
        if movers >= 16:
            break
        movers += sp.mover(str(rng.choice(["vehicle.car", "vehicle.truck", "vehicle.bus.rigid",
                                           "vehicle.motorcycle", "vehicle.bicycle"],
                                          p=[0.72, 0.08, 0.04, 0.08, 0.08])))
    return sp.agents


class _Spawner:
    """Places agents one by one, rejecting any that would overlap what is already there."""

    def __init__(self, town, ego, rng, duration):
        self.g, self.ego, self.rng, self.duration = town.geometry, ego, rng, duration
        self.town = town
        self.times = np.arange(0.0, duration + 1e-9, CHECK_DT)
        self.ego_xy, ego_yaw, _ = ego.state(self.times)
        length, width, ahead = EGO_FOOTPRINT
        ego_c = self.ego_xy + ahead * np.stack([pmath.cos(ego_yaw), pmath.sin(ego_yaw)], 1)
        self.occ = _Occupancy(self.times)
        self.occ.add(ego_c, ego_yaw, (0.5 * length, 0.5 * width))
        self.agents = []

    # ----------------------------------------------------------------- basics
    def min_dist_to_ego(self, xy) -> float:
        """Closest bird's-eye distance of a point (2,) or a track (M, 2) to the ego."""
        return float(np.min(pmath.hypot(*(self.ego_xy - np.asarray(xy)).T)))

    def seen_near(self, category) -> bool:
        return any(self.min_dist_to_ego(a.sample(self.times)[0]) <= NEAR
                   for a in self.agents if a.category == category)

    def accept(self, category, size, look, xy=None, yaw=0.0, path=None, profile=None,
               ridden=False, near=None) -> bool:
        """Add the agent unless it overlaps another (or, with ``near``, stays farther from the ego)."""
        if path is None:
            fxy, fyaw = np.tile(xy, (len(self.times), 1)), np.full(len(self.times), yaw)
        else:
            fxy, fyaw = path.at(profile.at(self.times)[0])
        if near is not None and self.min_dist_to_ego(fxy) > near:
            return False
        half = _footprint_half(size)
        if self.occ.collides(fxy, fyaw, half):
            return False
        self.occ.add(fxy, fyaw, half)
        self.agents.append(AgentTrack(len(self.agents), category, np.asarray(size), look, ridden,
                                      tuple(np.asarray(xy if xy is not None else (0.0, 0.0), float)),
                                      float(yaw), path, profile))
        return True

    def static(self, category, xy, yaw) -> bool:
        rng = self.rng
        return self.accept(category, draw_size(category, rng), draw_appearance(category, rng),
                           np.asarray(xy, float), yaw)

    # ----------------------------------------------------------------- traffic
    def mover(self, category, near=None) -> bool:
        """A vehicle (or cyclist) that passes a lane point near the ego at a random time tau.

        Its route starts at that point; at t = 0 it is about v tau metres before
        it, on the backward extension of the route's first straight (the same road).
        """
        g, rng, n, p = self.g, self.rng, self.g.n_blocks, self.g.pitch
        if category == "vehicle.bicycle":
            offset, v, radii = g.bike_offset, rng.uniform(3.0, 6.0), (2.5, 10.5)
        else:
            big = category in ("vehicle.truck", "vehicle.bus.rigid")
            offset, v, radii = g.drive_offset, rng.uniform(5.0, 11.0), ((6.0, 9.5) if big else (5.0, 9.0))
        tau = rng.uniform(0.0, self.duration)
        e_xy, _, _ = self.ego.state([tau])
        node = np.round(e_xy[0] / p).astype(int)             # the intersection nearest the ego
        if rng.random() < 0.3:
            node = node + rng.integers(-1, 2, size=2)
        node = np.clip(node, 0, n)
        legal = [d for d in range(4) if np.all(node + DIRS[d].astype(int) >= 0)
                 and np.all(node + DIRS[d].astype(int) <= n)]
        d = int(rng.choice(legal))
        path, _ = grid_route(g, rng, tuple(node), d, rng.uniform(0.0, 0.6), num_nodes=6,
                             offset=offset, radius_right=radii[0], radius_left=radii[1])
        cruise = [(0.0, v), (rng.uniform(5, 15), v * rng.uniform(0.7, 1.3))]
        profile = simulate_speed(path, self.duration, v, cruise, s0=-v * tau)
        size, look = draw_size(category, rng), draw_appearance(category, rng)
        if category == "vehicle.bicycle":
            size[2] = rng.uniform(1.65, 1.8)      # with its rider
        return self.accept(category, size, look, path=path, profile=profile, near=near,
                           ridden=category in ("vehicle.bicycle", "vehicle.motorcycle"))

    def park_near(self, category) -> bool:
        """Park one at a curb of the road the ego drives on at a random time, 5-30 m away."""
        g, rng, p = self.g, self.rng, self.g.pitch
        for _ in range(30):
            e_xy, e_yaw, _ = self.ego.state([rng.uniform(0.0, self.duration)])
            heading = np.round(e_yaw[0] / (np.pi / 2)) * (np.pi / 2)
            if abs(pmath.wrap_angle(e_yaw[0] - heading)) > np.deg2rad(3):
                continue                                  # the ego is turning then
            fwd = np.array([pmath.cos(heading), pmath.sin(heading)])
            left = np.array([-fwd[1], fwd[0]])
            size, look = draw_size(category, rng), draw_appearance(category, rng)
            side = 1.0 if rng.random() < 0.5 else -1.0    # +1: the ego's side of the road
            xy = (e_xy[0] + g.drive_offset * left - side * g.park_offset(size[0]) * left
                  + rng.uniform(5, 30) * rng.choice([-1.0, 1.0]) * fwd)
            along = pmath.dot_rows(xy, fwd)                             # keep clear of the intersections
            if abs(along - np.round(along / p) * p) < g.half_road + 0.5 * size[1] + 2.0:
                continue
            if self.accept(category, size, look, xy, heading if side > 0 else heading + np.pi,
                           near=NEAR):
                return True
        return False

    # ----------------------------------------------------------------- roadside
    def curbs(self):
        """Each curb of a nearby road segment: a work zone, a row of parked vehicles, or nothing."""
        g, rng = self.g, self.rng
        n, p = g.n_blocks, g.pitch
        work_zones = 0
        for i in range(n + 1):
            for j in range(n + 1):
                for d in range(4):
                    a = DIRS[d]
                    if not (0 <= i + a[0] <= n and 0 <= j + a[1] <= n):
                        continue
                    start = g.node_xy(i, j)
                    if self.min_dist_to_ego(start + 0.5 * p * a) > 70.0:
                        continue
                    right = np.array([a[1], -a[0]])
                    roll = rng.random()
                    if roll < 0.12 or (work_zones == 0 and roll < 0.3):
                        work_zones += 1
                        self._work_zone(start, a, right)
                    elif roll < 0.65:
                        self._parked_row(start, a, right)

    def _work_zone(self, start, a, right):
        """Cones along the lane edge and barriers along the curb, on a 14-22 m stretch."""
        g, rng = self.g, self.rng
        u0 = rng.uniform(g.half_road + 8, g.pitch - g.half_road - 30)
        length = rng.uniform(14, 22)
        for u in np.arange(u0, u0 + length, 3.0):
            self.static("movable_object.trafficcone", start + u * a + 3.9 * right, 0.0)
        for u in np.arange(u0 + 2.0, u0 + length - 1.0, 2.8):   # long side (width) along the road
            self.static("movable_object.barrier", start + u * a + 5.4 * right,
                        pmath.arctan2(a[1], a[0]) + np.pi / 2)

    def _parked_row(self, start, a, right):
        g, rng = self.g, self.rng
        u = g.half_road + rng.uniform(6, 12)
        while u < g.pitch - g.half_road - 8:
            category = str(rng.choice(["vehicle.car", "vehicle.truck", "vehicle.motorcycle",
                                       "vehicle.trailer"], p=[0.8, 0.08, 0.06, 0.06]))
            size = draw_size(category, rng)
            u += 0.5 * size[1]
            if u + 0.5 * size[1] > g.pitch - g.half_road - 6:
                break
            if rng.random() < 0.8:
                xy = start + u * a + g.park_offset(size[0]) * right
                self.accept(category, size, draw_appearance(category, rng), xy, pmath.arctan2(a[1], a[0]))
            u += 0.5 * size[1] + rng.uniform(0.8, 3.0)

    def lots_and_sites(self):
        """Cars in nearby parking bays; fences, cones and machines in nearby construction sites."""
        rng = self.rng
        for x, y, yaw in self.town.parking_bays:
            if self.min_dist_to_ego((x, y)) <= 70.0 and rng.random() < 0.65:
                self.static("vehicle.car" if rng.random() < 0.93 else "vehicle.motorcycle", (x, y), yaw)
        for x0, y0, x1, y1, sx, sy in self.town.construction_sites:
            if self.min_dist_to_ego((0.5 * (x0 + x1), 0.5 * (y0 + y1))) > 80.0:
                continue
            for start, along, inward, L in _sides(x0, y0, x1, y1, 1.0):
                for u in np.arange(3.0, L - 3.0, 2.7):
                    if rng.random() < 0.8:
                        self.static("movable_object.barrier", start + u * along,
                                    pmath.arctan2(along[1], along[0]) + np.pi / 2)
            for _ in range(rng.integers(2, 4)):
                # Spots clear of the structure and the crane, the ones nearest the ego first.
                category = "vehicle.construction" if rng.random() < 0.75 else "vehicle.trailer"
                spots = np.stack([rng.uniform(x0 + 6, x1 - 6, 12), rng.uniform(y0 + 6, y1 - 6, 12)], 1)
                yaws = rng.uniform(-np.pi, np.pi, 12)
                clear = (np.max(np.abs(spots - (sx, sy)), axis=1) > 11) \
                    & (pmath.hypot(*(spots - (sx - 10, sy + 10)).T) > 6)
                dist = np.array([self.min_dist_to_ego(xy) for xy in spots])
                for k in np.argsort(np.where(clear, dist, np.inf))[:int(clear.sum())]:
                    if self.static(category, spots[k], yaws[k]):
                        break
            for _ in range(rng.integers(3, 7)):
                xy = np.array([rng.uniform(x0 + 3, x1 - 3), rng.uniform(y0 + 3, y1 - 3)])
                if np.max(np.abs(xy - (sx, sy))) > 8:
                    self.static("movable_object.trafficcone", xy, 0.0)

    # ----------------------------------------------------------------- sidewalks
    def _near_blocks(self, radius=75.0):
        g = self.g
        out = []
        for i in range(g.n_blocks):
            for j in range(g.n_blocks):
                x0, y0, x1, y1 = g.block_rect(i, j)
                if self.min_dist_to_ego((0.5 * (x0 + x1), 0.5 * (y0 + y1))) <= radius:
                    out.append((i, j))
        return out

    def sidewalks(self):
        """Bins near the curb; bicycle racks near the inner edge with bicycles parked along them.

        Cross-section of a sidewalk from the curb: lamps at 0.5 m, bins at 1.0 m,
        pedestrians walk at 1.6-2.1 m, parked bicycles at 2.85 m, racks at 3.75 m.
        """
        rng = self.rng
        for i, j in self._near_blocks():
            for start, along, inward, L in _sides(*self.g.block_rect(i, j), 0.0):
                yaw = pmath.arctan2(along[1], along[0])
                for _ in range(rng.poisson(0.8)):
                    self.static("movable_object.pushable_pullable",
                                start + rng.uniform(3, L - 3) * along + 1.0 * inward, yaw)
                if rng.random() < 0.25:
                    u = rng.uniform(6, L - 10)
                    self.static("static_object.bicycle_rack", start + u * along + 3.75 * inward, yaw)
                    for k in range(rng.integers(1, 4)):
                        bike_yaw = yaw if rng.random() < 0.5 else yaw + np.pi
                        self.static("vehicle.bicycle",
                                    start + (u - 2.2 + 2.2 * k) * along + 2.85 * inward, bike_yaw)

    def pedestrians(self):
        """About 2.5 per nearby block, walking round its sidewalk (a quarter stand still)."""
        g, rng = self.g, self.rng
        category = "human.pedestrian.adult"
        for i, j in self._near_blocks():
            for _ in range(rng.poisson(2.5)):
                offset = rng.uniform(1.6, 2.1)
                loop = closed_loop_path(*g.block_rect(i, j, offset), radius=1.0, laps=2,
                                        clockwise=bool(rng.random() < 0.5), start_frac=rng.random())
                size, look = draw_size(category, rng), draw_appearance(category, rng)
                if rng.random() < 0.25:
                    xy, _ = loop.at([rng.uniform(0, loop.length / 2)])
                    self.accept(category, size, look, xy[0], float(rng.uniform(-np.pi, np.pi)))
                else:
                    v = rng.uniform(0.9, 1.6)
                    profile = simulate_speed(loop, self.duration, v, [(0.0, v)], a_lat=4.0)
                    self.accept(category, size, look, path=loop, profile=profile)


def _sides(x0, y0, x1, y1, inset):
    """(start, along, inward, length) of the four sides of a rectangle, inset inwards."""
    x0, y0, x1, y1 = x0 + inset, y0 + inset, x1 - inset, y1 - inset
    return [(np.array([x0, y0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), x1 - x0),
            (np.array([x1, y0]), np.array([0.0, 1.0]), np.array([-1.0, 0.0]), y1 - y0),
            (np.array([x1, y1]), np.array([-1.0, 0.0]), np.array([0.0, -1.0]), x1 - x0),
            (np.array([x0, y1]), np.array([0.0, -1.0]), np.array([1.0, 0.0]), y1 - y0)]


def agents_at(agents: list, t: float):
    """The primitives of all agents at time t, and their (xy, yaw, velocity) states.

    Returns (PrimitiveSet with the agents' parts, list of (agent, xy (2,), yaw, vel (2,))).
    """
    b = PrimitiveBuilder()
    states = []
    for agent in agents:
        xy, yaw, vel = agent.sample([t])
        add_agent_shape(b, agent.category, agent.size, xy[0], float(yaw[0]), agent.instance_id,
                        agent.look, agent.ridden)
        states.append((agent, xy[0], float(yaw[0]), vel[0]))
    return b.build(), states
