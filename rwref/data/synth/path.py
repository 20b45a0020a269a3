"""Smooth 2D paths: straight lines joined by circular arcs ("fillets").

A path is given by corner points P_0 .. P_{n-1} and a turn radius per inner
corner. At corner k with incoming direction a and outgoing direction b, the
signed turn angle is theta = atan2(a x b, a . b); the fillet of radius R starts
d = R tan(|theta| / 2) before the corner (T1 = P_k - d a) and ends d after it
(T2 = P_k + d b); its centre is T1 + R sign(theta) left(a). The heading is then
continuous along the whole path (G1), which is what "headings follow the
motion" needs. Arc length s runs from 0 at P_0; beyond either end the path is
extended along its first / last straight line.

``grid_route`` builds lane paths on the town's road grid (right-hand traffic).
Directions are integers: 0 = +x, 1 = +y, 2 = -x, 3 = -y; a left turn is +1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import pmath

__all__ = ["Path", "RouteNode", "grid_route", "DIRS", "closed_loop_path"]

DIRS = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])


def _right(v):
    return np.array([v[1], -v[0]])


def _left(v):
    return np.array([-v[1], v[0]])


class Path:
    """Lines and fillet arcs through ``corners`` (n, 2); ``radii`` (n,) per corner (ends unused)."""

    def __init__(self, corners, radii):
        P = np.asarray(corners, dtype=np.float64)
        radii = np.asarray(radii, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 2 or len(P) < 2:
            raise ValueError(f"Path corners: expected (n >= 2, 2), got {P.shape}")
        if radii.shape != (len(P),):
            raise ValueError(f"Path radii: expected ({len(P)},), got {radii.shape}")
        legs = np.diff(P, axis=0)
        leg_len = pmath.hypot(legs[:, 0], legs[:, 1])
        if np.any(leg_len < 1e-9):
            raise ValueError("Path corners: two consecutive corners coincide")
        dirs = legs / leg_len[:, None]
        # Segments: kind 0 = line (start, dir), kind 1 = arc (centre, R, phi0, sign).
        self._kind, self._len, self._geom = [], [], []
        self.corner_s = np.zeros(len(P))     # s at T1 of each corner (the fillet start)
        cursor, s = P[0], 0.0
        for k in range(1, len(P) - 1):
            a, b = dirs[k - 1], dirs[k]
            theta = pmath.arctan2(a[0] * b[1] - a[1] * b[0], pmath.dot_rows(a, b))
            d = radii[k] * pmath.tan(abs(theta) / 2.0) if abs(theta) > 1e-9 else 0.0
            T1, T2 = P[k] - d * a, P[k] + d * b
            s = self._line(cursor, T1, a, s)
            self.corner_s[k] = s
            if d > 0.0:
                sign = np.sign(theta)
                C = T1 + radii[k] * sign * _left(a)
                phi0 = pmath.arctan2(T1[1] - C[1], T1[0] - C[0])
                self._kind.append(1)
                self._len.append(radii[k] * abs(theta))
                self._geom.append((C[0], C[1], radii[k], phi0, sign))
                s += radii[k] * abs(theta)
            cursor = T2
        s = self._line(cursor, P[-1], dirs[-1], s)
        self.corner_s[-1] = s
        self.length = s
        self._start = np.concatenate([[0.0], np.cumsum(self._len)[:-1]])
        self.dirs = dirs

    def _line(self, p0, p1, direction, s):
        L = float(pmath.dot_rows(p1 - p0, direction))    # signed: negative if two fillets overlap
        if L < -1e-9:
            raise ValueError("Path: the fillets of neighbouring corners overlap; use smaller radii")
        if L > 1e-12:
            self._kind.append(0)
            self._len.append(L)
            self._geom.append((p0[0], p0[1], direction[0], direction[1], 0.0))
        return s + max(L, 0.0)

    def arcs(self) -> list:
        """(s_start, s_end, radius) of every arc segment."""
        return [(st, st + L, g[2]) for st, L, k, g in zip(self._start, self._len, self._kind, self._geom)
                if k == 1]

    def at(self, s):
        """Position (M, 2) and heading (M,) at arc lengths s (M,)."""
        s = np.atleast_1d(np.asarray(s, dtype=np.float64))
        seg = np.clip(np.searchsorted(self._start, s, side="right") - 1, 0, len(self._start) - 1)
        # Before the start / after the end: extend along the first / last line.
        seg = np.where(s < 0, 0, seg)
        xy = np.zeros((len(s), 2))
        heading = np.zeros(len(s))
        for j in np.unique(seg):
            m = seg == j
            u = s[m] - self._start[j]
            g = self._geom[j]
            if self._kind[j] == 0:
                xy[m, 0], xy[m, 1] = g[0] + u * g[2], g[1] + u * g[3]
                heading[m] = pmath.arctan2(g[3], g[2])
            else:
                cx, cy, R, phi0, sign = g
                phi = phi0 + sign * u / R
                xy[m, 0], xy[m, 1] = cx + R * pmath.cos(phi), cy + R * pmath.sin(phi)
                heading[m] = phi + sign * np.pi / 2
        return xy, pmath.arctan2(pmath.sin(heading), pmath.cos(heading))


@dataclass
class RouteNode:
    node: tuple            # (i, j) grid node
    dir_in: int            # direction arriving
    dir_out: int           # direction leaving
    s_corner: float        # arc length where the manoeuvre at this node starts (fillet start)
    s_stop: float          # arc length of the stop line before the node

    @property
    def turn(self) -> str:
        return {0: "straight", 1: "left", 3: "right"}[(self.dir_out - self.dir_in) % 4]


def grid_route(geometry, rng, start_node, start_dir, start_frac, num_nodes, offset,
               radius_right, radius_left, forced_turns=None, margin=0):
    """A right-hand-traffic lane path along the road grid, turning at random.

    Starts ``start_frac`` of a block pitch past ``start_node`` heading
    ``start_dir``, at lateral ``offset`` right of the road centre line. At each
    of the next ``num_nodes`` nodes it goes straight (p 0.5), left or right
    (p 0.25 each), never making a U-turn or leaving the nodes [margin, n -
    margin]. ``forced_turns`` maps a node number (1 = first node reached) to
    "turn" (left or right) or "straight". Returns (Path, [RouteNode]).
    """
    if not 0.0 <= start_frac <= 0.7:
        raise ValueError(f"start_frac must be in [0, 0.7] (room for the first fillet), got {start_frac}")
    n = geometry.n_blocks
    forced_turns = forced_turns or {}
    node = np.array(start_node, dtype=int)
    d = int(start_dir)
    start = geometry.node_xy(*node) + start_frac * geometry.pitch * DIRS[d] + offset * _right(DIRS[d])
    corners, radii, info = [start], [0.0], []
    for k in range(1, num_nodes + 1):
        node = node + DIRS[d].astype(int)
        options = []
        for turn, delta, p in (("straight", 0, 0.5), ("left", 1, 0.25), ("right", 3, 0.25)):
            nd = (d + delta) % 4
            nxt = node + DIRS[nd].astype(int)
            if np.all(nxt >= margin) and np.all(nxt <= n - margin):
                want = forced_turns.get(k)
                if want is None or (want == "turn") == (turn != "straight"):
                    options.append((turn, nd, p))
        if not options:       # the forced choice is impossible here: take any legal one
            options = [(t, (d + dl) % 4, p) for t, dl, p in
                       (("straight", 0, 0.5), ("left", 1, 0.25), ("right", 3, 0.25))
                       if np.all(node + DIRS[(d + dl) % 4].astype(int) >= margin)
                       and np.all(node + DIRS[(d + dl) % 4].astype(int) <= n - margin)]
        probs = np.array([o[2] for o in options])
        turn, nd, _ = options[rng.choice(len(options), p=probs / probs.sum())]
        a, b = DIRS[d], DIRS[nd]
        centre = geometry.node_xy(*node)
        corners.append(centre + offset * _right(a) + (offset * _right(b) if nd != d else 0.0))
        radii.append({"straight": 0.0, "left": radius_left, "right": radius_right}[turn])
        info.append((tuple(int(v) for v in node), d, nd))
        d = nd
    end = geometry.node_xy(*node) + 0.5 * geometry.pitch * DIRS[d] + offset * _right(DIRS[d])
    corners.append(end)
    radii.append(0.0)
    path = Path(np.array(corners), np.array(radii))
    nodes = []
    for k, (nd_ij, din, dout) in enumerate(info, start=1):
        a = DIRS[din]
        T1 = path.at(path.corner_s[k])[0][0]
        stop_point = geometry.node_xy(*nd_ij) - (0.5 * geometry.road_width + 1.5) * a
        nodes.append(RouteNode(nd_ij, din, dout, float(path.corner_s[k]),
                               float(path.corner_s[k] - pmath.dot_rows(T1 - stop_point, a))))
    return path, nodes


def closed_loop_path(xmin, ymin, xmax, ymax, radius, laps: int = 3, clockwise: bool = False,
                     start_frac: float = 0.0):
    """A rounded-rectangle loop (e.g. a sidewalk around a block), repeated ``laps`` times.

    Starts at ``start_frac`` of the way along the first side. Counter-clockwise
    unless ``clockwise``.
    """
    ring = np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]])
    if clockwise:
        ring = ring[::-1]
    side = ring[1] - ring[0]
    L = float(pmath.hypot(*side))
    if L <= 2 * radius + 0.2:
        raise ValueError(f"closed_loop_path: sides of {L} m are too short for radius {radius}")
    # Start on a straight part of the first side (clear of both fillets).
    start = ring[0] + np.clip(start_frac * L, radius + 0.1, L - radius - 0.1) / L * side
    pts = [start] + [ring[(1 + k) % 4] for k in range(4 * laps)] + [start]
    radii = [0.0] + [radius] * (4 * laps) + [0.0]
    return Path(np.array(pts), np.array(radii))
