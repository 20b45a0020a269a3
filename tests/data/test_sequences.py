import numpy as np
import pytest
from _handmade import TABLE_DISPLACEMENT_ATOL, TABLE_HEADING_ATOL, ego_pose, handmade_preset

from rwref.data.dataset import TinyDataset
from rwref.data.sequences import (SceneSequences, relative_waypoints, relative_yaws,
                                  step_displacements, window_centres)
from rwref.data.transforms import apply_transform, invert_transform


def _poses(n, speed, yaw_rate):
    return np.stack([ego_pose(0.5 * k, speed, yaw_rate) for k in range(n)])


def test_straight_drive_5mps_gives_2p5_per_step():
    E = _poses(6, 5.0, 0.0)          # heading 0.3 rad in the global frame: must not matter
    np.testing.assert_allclose(step_displacements(E), np.tile([2.5, 0.0], (5, 1)), atol=1e-12)
    np.testing.assert_allclose(relative_waypoints(E, 0)[1:], [[2.5 * k, 0] for k in range(1, 6)],
                               atol=1e-12)
    np.testing.assert_allclose(relative_yaws(E), 0.0, atol=1e-12)
    # waypoints relative to a later frame: the past lies behind (x < 0)
    np.testing.assert_allclose(relative_waypoints(E, 2)[0], [-5.0, 0.0], atol=1e-12)


def test_left_turn_gives_positive_y():
    v, w, dt = 5.0, 0.4, 0.5
    E = _poses(5, v, w)
    steps = step_displacements(E)
    # the chord of a circular arc, seen from its start: (v/w sin(w dt), v/w (1 - cos(w dt)))
    expected = [v / w * np.sin(w * dt), v / w * (1 - np.cos(w * dt))]
    np.testing.assert_allclose(steps, np.tile(expected, (4, 1)), atol=1e-12)
    assert (steps[:, 1] > 0).all()
    np.testing.assert_allclose(relative_yaws(E), w * dt, atol=1e-12)
    way = relative_waypoints(E, 0)
    assert np.all(np.diff(way[:, 1]) > 0)   # cumulative: keeps curving left
    # a right turn mirrors it
    assert (step_displacements(_poses(3, v, -w))[:, 1] < 0).all()


def test_cumulative_is_not_the_sum_of_steps_in_a_turn():
    E = _poses(4, 5.0, 0.6)
    steps, way = step_displacements(E), relative_waypoints(E, 0)[1:]
    assert not np.allclose(np.cumsum(steps, axis=0), way, atol=1e-3)  # steps live in moving frames
    np.testing.assert_allclose(np.cumsum(step_displacements(_poses(4, 5.0, 0.0)), axis=0),
                               relative_waypoints(_poses(4, 5.0, 0.0), 0)[1:], atol=1e-12)


def test_window_centres():
    assert list(window_centres(11, 5, 6)) == [4]
    assert list(window_centres(14, 5, 6)) == [4, 5, 6, 7]
    with pytest.raises(ValueError, match="scene 'scene-x' has 10 keyframes.*5 \\+ 6 = 11"):
        window_centres(10, 5, 6, "scene-x")


def test_scene_windows(handmade_root, handmade):
    recs, _ = handmade
    ds = TinyDataset(handmade_root, handmade_preset(history=2, future=1), "train")
    seq = SceneSequences(ds)
    assert len(seq) == 2                    # 4 keyframes, H + F = 3
    w0, w1 = seq[0], seq[1]
    assert w0.occ.shape == (3, 50, 50, 4) and w0.history == 2
    # the poses come from the tables, at their storage precision (see _handmade)
    atol = TABLE_DISPLACEMENT_ATOL
    np.testing.assert_allclose(w0.step_displacement[1:], [[2.5, 0.0]] * 2, rtol=0, atol=atol)
    assert not w0.step_valid[0] and w1.step_valid.all()
    np.testing.assert_allclose(w1.step_displacement, [[2.5, 0.0]] * 3, rtol=0, atol=atol)
    np.testing.assert_allclose(w1.future_steps, [[2.5, 0.0]], rtol=0, atol=atol)
    np.testing.assert_allclose(w1.future_waypoints, [[2.5, 0.0]], rtol=0, atol=atol)
    # agents at the future frame (keyframe 3 for window 1), in the current (keyframe 2) frame
    kf_cur, kf_fut = recs[0].keyframes[2], recs[0].keyframes[3]
    inv = invert_transform(kf_cur.ego_to_global)
    got = {round(b[3], 3): b for b in w1.agent_boxes[0][w1.agent_mask[0]]}
    for ag in kf_fut.agents:
        b = got[round(float(ag.size[0]), 3)]
        # the stored box centre relative to the stored ego position
        np.testing.assert_allclose(b[:3], apply_transform(inv, ag.center[None])[0], rtol=0,
                                   atol=TABLE_DISPLACEMENT_ATOL)
        np.testing.assert_allclose(b[3:6], ag.size)
        expected_yaw = np.angle(np.exp(1j * (ag.yaw - 0.3)))      # ego heading is 0.3
        assert b[6] == pytest.approx(expected_yaw, abs=2 * TABLE_HEADING_ATOL)   # two stored headings
    assert w1.agent_mask[0].sum() == 3
    car = w1.agent_class[0][np.argmin(np.abs(w1.agent_boxes[0][:, 3] - 1.9))]
    assert car == 4


def test_turning_scene_has_left_steps(handmade_root):
    ds = TinyDataset(handmade_root, handmade_preset(history=2, future=1), "val")  # yaw rate 0.2
    w = SceneSequences(ds)[1]
    assert (w.step_displacement[:, 1] > 0).all()
    np.testing.assert_allclose(w.step_yaw, 0.1, atol=1e-9)


def test_too_short_scene(handmade_root):
    ds = TinyDataset(handmade_root, handmade_preset(history=3, future=2), "train")
    with pytest.raises(ValueError, match="scene 'scene-0001' has 4 keyframes"):
        SceneSequences(ds)
    assert len(SceneSequences(ds, skip_short=True)) == 0
