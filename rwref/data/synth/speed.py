"""Speed profiles along a path: cruise-speed changes, slowing for turns, stops.

A vehicle moves along its path's arc length s(t). We integrate
    s' = v,   v' = clip(v_allow(t, s) - v, -a_brake dt, a_acc dt) / dt
with a small time step dt, where the allowed speed is the minimum of
* the cruise target of the current time (piecewise constant: speed changes),
* for every arc ahead, sqrt(v_turn^2 + 2 a_dec dist) with v_turn = sqrt(a_lat R)
  (a comfortable lateral acceleration a_lat in the turn, and braking early
  enough at a_dec to reach it), and
* for the next stop line, sqrt(2 a_dec dist): the vehicle comes to rest at the
  line, waits ``dwell`` seconds, then drives on.
a_dec (the planned deceleration) is below a_brake (the hardest allowed), so a
plan is always feasible. The result is sampled densely; ``SpeedProfile.at``
interpolates s and v at any times.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SpeedProfile", "simulate_speed"]


@dataclass
class SpeedProfile:
    t: np.ndarray      # (M,) times (s), from 0
    s: np.ndarray      # (M,) arc length (m)
    v: np.ndarray      # (M,) speed (m/s)

    def at(self, times):
        """(s, v) at the given times; times must lie within the simulated span."""
        times = np.atleast_1d(np.asarray(times, dtype=np.float64))
        if times.min() < self.t[0] - 1e-9 or times.max() > self.t[-1] + 1e-9:
            raise ValueError(f"SpeedProfile.at: times outside the simulated span "
                             f"[{self.t[0]}, {self.t[-1]}]")
        return np.interp(times, self.t, self.s), np.interp(times, self.t, self.v)


def simulate_speed(path, duration: float, v0: float, cruise: list, stops: list = (),
                   s0: float = 0.0, dt: float = 0.02, a_acc: float = 1.6, a_dec: float = 2.0,
                   a_brake: float = 3.5, a_lat: float = 2.0) -> SpeedProfile:
    """Simulate s(t), v(t) on ``path`` over [0, duration].

    cruise: [(t_start, v_target), ...] sorted by t_start (the first at t = 0).
    stops:  [(s_stop, dwell_seconds), ...] sorted by s_stop.
    """
    if not cruise or cruise[0][0] > 0:
        raise ValueError("simulate_speed: cruise must start with an entry at t = 0")
    turn_limits = [(s_a, s_b, np.sqrt(a_lat * R)) for s_a, s_b, R in path.arcs()]
    stops = [list(x) for x in stops]
    steps = int(np.ceil(duration / dt)) + 1
    t_out, s_out, v_out = np.zeros(steps), np.zeros(steps), np.zeros(steps)
    s, v, wait_until, c = s0, float(v0), -1.0, 0
    for i in range(steps):
        t = i * dt
        t_out[i], s_out[i], v_out[i] = t, s, v
        while c + 1 < len(cruise) and cruise[c + 1][0] <= t:
            c += 1
        if t < wait_until:
            continue                          # standing at a stop line
        v_allow = cruise[c][1]
        for s_a, s_b, v_turn in turn_limits:
            if s < s_b:
                v_allow = min(v_allow, np.sqrt(v_turn ** 2 + 2 * a_dec * max(0.0, s_a - s)))
        if stops:
            dist = stops[0][0] - s
            if dist < 0.3 and v < 0.4:        # arrived: stand still, then drive on
                v, wait_until = 0.0, t + stops[0][1]
                stops.pop(0)
                continue
            v_allow = min(v_allow, np.sqrt(2 * a_dec * max(0.0, dist)))
        v_new = v + np.clip(v_allow - v, -a_brake * dt, a_acc * dt)
        v_new = max(0.0, v_new)
        s += 0.5 * (v + v_new) * dt
        v = v_new
    return SpeedProfile(t_out, s_out, v_out)
