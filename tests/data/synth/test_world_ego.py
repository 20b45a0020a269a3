"""Paths, speed profiles and the ego route: smooth, turning, stopping, changing speed."""

import numpy as np
import pytest

from rwref.config import get_preset
from rwref.data.synth.ego import plan_ego
from rwref.data.synth.layout import TownGeometry
from rwref.data.synth.path import Path, closed_loop_path, grid_route
from rwref.data.synth.speed import simulate_speed


def test_fillet_path_geometry():
    # An L: 0 -> (20, 0) -> (20, 20), fillet radius 5 at the corner.
    p = Path(np.array([[0.0, 0.0], [20.0, 0.0], [20.0, 20.0]]), np.array([0.0, 5.0, 0.0]))
    assert p.length == pytest.approx(15.0 + 0.5 * np.pi * 5.0 + 15.0)
    xy, yaw = p.at([0.0, 15.0, 15.0 + 1.25 * np.pi, p.length, p.length + 3.0, -2.0])
    np.testing.assert_allclose(xy[1], [15.0, 0.0], atol=1e-12)                 # fillet start
    np.testing.assert_allclose(xy[2], [15.0 + 5 * np.sin(np.pi / 4), 5 - 5 * np.cos(np.pi / 4)],
                               atol=1e-12)                                     # arc middle
    np.testing.assert_allclose(yaw[2], np.pi / 4, atol=1e-12)
    np.testing.assert_allclose(xy[3], [20.0, 20.0], atol=1e-12)
    np.testing.assert_allclose(xy[4], [20.0, 23.0], atol=1e-12)                 # extended
    np.testing.assert_allclose(xy[5], [-2.0, 0.0], atol=1e-12)
    # Arc length parameterisation: chord lengths of a fine sampling add up to the length.
    s = np.linspace(0, p.length, 4001)
    xy, yaw = p.at(s)
    assert np.hypot(*np.diff(xy, axis=0).T).sum() == pytest.approx(p.length, rel=1e-6)
    # G1: the heading is continuous and is the direction of motion.
    assert np.abs(np.diff(np.unwrap(yaw))).max() < 2 * (s[1] - s[0]) / 5.0
    motion = np.arctan2(*np.diff(xy, axis=0)[:, ::-1].T)
    np.testing.assert_allclose(np.angle(np.exp(1j * (motion - yaw[:-1]))), 0, atol=1e-3)
    with pytest.raises(ValueError, match="overlap"):
        Path(np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 20.0]]), np.array([0.0, 5.0, 0.0]))


def test_grid_route_lanes_and_loops(rng):
    g = TownGeometry()
    path, nodes = grid_route(g, rng, (3, 3), 0, 0.5, num_nodes=4, offset=1.9, radius_right=5.0,
                             radius_left=9.0, forced_turns={1: "turn"})
    assert nodes[0].turn in ("left", "right")
    xy, _ = path.at([0.0])
    np.testing.assert_allclose(xy[0], [3.5 * g.pitch, 3 * g.pitch - 1.9])    # right of centre (+x)
    assert nodes[0].s_stop < nodes[0].s_corner
    loop = closed_loop_path(0, 0, 10, 20, radius=1.0, laps=2)
    assert loop.length == pytest.approx(2 * (2 * (10 + 20) - 8 + 2 * np.pi), rel=1e-9)


def test_speed_profile_limits_and_stop():
    p = Path(np.array([[0.0, 0.0], [200.0, 0.0]]), np.zeros(2))
    prof = simulate_speed(p, 30.0, 10.0, [(0.0, 10.0)], stops=[(80.0, 2.0)])
    acc = np.diff(prof.v) / np.diff(prof.t)
    assert acc.max() <= 1.6 + 1e-9 and acc[prof.v[1:] > 0.5].min() >= -3.5 - 1e-9
    stopped = prof.v == 0
    assert stopped.any()
    s_stop = prof.s[stopped]
    assert np.all(np.abs(s_stop - 80.0) < 0.5)
    assert (prof.t[stopped].max() - prof.t[stopped].min()) >= 2.0 - 0.05
    assert prof.v[-1] > 5.0                                  # drives on after the dwell
    with pytest.raises(ValueError, match="cruise"):
        simulate_speed(p, 5.0, 1.0, [(1.0, 5.0)])


@pytest.mark.parametrize("scene", range(10))
def test_default_scene_ego_turns_stops_and_changes_speed(scene):
    preset = get_preset("tiny")
    duration = (preset.data.keyframes_per_scene - 1) * 0.5
    ego = plan_ego(TownGeometry(), np.random.default_rng([0, scene]), duration)
    t = np.arange(preset.data.keyframes_per_scene) * 0.5
    xy, yaw, v = ego.state(t)
    heading = np.unwrap(yaw)
    assert np.ptp(heading) > np.deg2rad(80)                          # at least one turn
    assert v.max() - v.min() > 3.0                                   # speed changes
    assert v.min() < 0.1                                             # and a stop
    # Smooth headings: at most 45 degrees per 0.5 s, no kinks in the yaw rate's sign noise.
    assert np.abs(np.diff(heading)).max() < np.deg2rad(45)
    # The heading follows the motion wherever the car moves.
    step = np.diff(xy, axis=0)
    moving = np.hypot(*step.T) > 1.0
    motion = np.arctan2(step[:, 1], step[:, 0])
    mid = 0.5 * (heading[1:] + heading[:-1])
    assert np.all(np.abs(np.angle(np.exp(1j * (motion - mid))))[moving] < np.deg2rad(12))
    # Poses: rotation about z only, on the ground.
    T = ego.ego_to_global(5.0)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    assert T[2, 3] == 0.0 and T[2, 2] == 1.0
