"""Agents: no overlaps, headings follow motion, shapes stay inside their boxes."""

import numpy as np
import pytest

from rwref.config import get_preset
from rwref.data.classes import LIDARSEG_CATEGORIES
from rwref.data.synth.agents import agents_at, boxes_overlap_bev
from rwref.data.synth.ego import EGO_FOOTPRINT
from rwref.data.synth.generate import plan_scene
from rwref.data.synth.shapes import CATEGORY_SIZES


def test_separating_axis_overlap_by_hand():
    c = np.array([[0.0, 0.0]])
    half = (0.5, 0.5)
    assert not boxes_overlap_bev(c, np.zeros(1), half, c + [1.5, 0.0], np.zeros(1), half)[0]
    assert boxes_overlap_bev(c, np.zeros(1), half, c + [0.9, 0.9], np.zeros(1), half)[0]
    # A diamond (square turned 45 degrees) reaches 0.707 along x: touching within 1.207.
    assert boxes_overlap_bev(c, np.zeros(1), half, c + [1.15, 0.0], np.full(1, np.pi / 4), half)[0]
    assert not boxes_overlap_bev(c, np.zeros(1), half, c + [1.25, 0.0], np.full(1, np.pi / 4), half)[0]
    # Two long thin boxes crossing in an X overlap although no corner is inside the other.
    assert boxes_overlap_bev(c, np.zeros(1), (3.0, 0.1), c, np.full(1, np.pi / 2), (3.0, 0.1))[0]


@pytest.fixture(scope="module")
def scene_plan():
    return plan_scene(get_preset("tiny"), 0, 3)


def test_agents_never_overlap_each_other_or_the_ego(scene_plan):
    _, ego, _, agents, duration = scene_plan
    assert len(agents) > 50
    times = np.arange(0.0, duration + 1e-9, 0.5)
    exy, eyaw, _ = ego.state(times)
    length, width, ahead = EGO_FOOTPRINT
    ego_c = exy + ahead * np.stack([np.cos(eyaw), np.sin(eyaw)], 1)
    tracks = [a.sample(times) for a in agents]
    for k, (a, (xy, yaw, _)) in enumerate(zip(agents, tracks)):
        half = (0.5 * a.size[1], 0.5 * a.size[0])
        assert not boxes_overlap_bev(xy, yaw, half, ego_c, eyaw, (0.5 * length, 0.5 * width)).any()
        for b, (xy2, yaw2, _) in zip(agents[k + 1:], tracks[k + 1:]):
            near = np.hypot(*(xy - xy2).T) < np.hypot(*half) + 0.5 * np.hypot(*b.size[:2])
            if near.any():
                assert not boxes_overlap_bev(xy[near], yaw[near], half, xy2[near], yaw2[near],
                                             (0.5 * b.size[1], 0.5 * b.size[0])).any()


def test_categories_sizes_and_headings(scene_plan):
    _, _, _, agents, duration = scene_plan
    names = {n for _, n in LIDARSEG_CATEGORIES}
    times = np.arange(0.0, duration + 1e-9, 0.5)
    moving = 0
    for a in agents:
        assert a.category in names and a.category in CATEGORY_SIZES
        mean, std = (np.array(v) for v in CATEGORY_SIZES[a.category])
        if a.category == "vehicle.bicycle" and a.ridden:   # the box includes the rider
            mean = mean.copy()
            mean[2] = 1.72
        assert np.all(a.size > 0) and np.all(np.abs(a.size - mean) <= 2 * std + 0.1)
        xy, yaw, vel = a.sample(times)
        speed = np.hypot(*vel.T)
        go = speed > 0.5
        if go.any():
            moving += 1
            np.testing.assert_allclose(np.angle(np.exp(1j * (np.arctan2(vel[go, 1], vel[go, 0])
                                                              - yaw[go]))), 0, atol=1e-9)
    assert moving >= 10
    assert len({a.instance_id for a in agents}) == len(agents)


def test_agent_shapes_lie_inside_their_boxes(scene_plan):
    _, _, _, agents, _ = scene_plan
    prims, states = agents_at(agents, 3.0)
    centres, radii, z_lo, z_hi = prims.object_bounds()
    inst = prims.inst[:prims.num_objects]
    by_id = {a.instance_id: (a, xy, yaw) for a, xy, yaw, _ in states}
    assert set(inst.tolist()) == set(by_id)
    for p in range(prims.num_objects):
        a, xy, yaw = by_id[inst[p]]
        assert z_lo[p] >= -1e-9 and z_hi[p] <= a.size[2] + 1e-9
        # Bird's-eye: the bounding circle's centre is inside the agent's footprint.
        c, s = np.cos(yaw), np.sin(yaw)
        d = centres[p] - xy
        along, across = c * d[0] + s * d[1], -s * d[0] + c * d[1]
        assert abs(along) <= 0.5 * a.size[1] + 1e-9 and abs(across) <= 0.5 * a.size[0] + 1e-9
    # Box parts: every corner inside the annotation box.
    for bx in prims.boxes:
        a, xy, yaw = by_id[prims.inst[np.flatnonzero((prims.boxes == bx).all(1))[0]]]
        for sx in (-1, 1):
            for sy in (-1, 1):
                corner = bx[:2] + np.array([[bx[6], -bx[7]], [bx[7], bx[6]]]) @ [sx * bx[3], sy * bx[4]]
                d = corner - xy
                along = np.cos(yaw) * d[0] + np.sin(yaw) * d[1]
                across = -np.sin(yaw) * d[0] + np.cos(yaw) * d[1]
                assert abs(along) <= 0.5 * a.size[1] + 1e-6
                assert abs(across) <= 0.5 * a.size[0] + 1e-6
