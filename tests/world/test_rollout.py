"""Greedy rollout (2 s history -> 3 s forecast) and the waypoint composition."""

import numpy as np
import pytest

from rwref.world.rollout import rollout
from rwref.world.trajectory import (arc_heading_change, rotate_into_next_frame,
                                    waypoints_from_steps)


def test_rollout_length_and_feedback(rng, make_model, make_inputs):
    model = make_model(rng, max_frames=10)
    idx, disp, _ = make_inputs(rng, B=2, T=5)
    r = rollout(model, idx, disp, steps=6)
    assert r.indices.shape == (2, 6, 2, 4, 4) and r.disp.shape == (2, 6, 2)
    assert r.indices.min() >= 0 and r.indices.max() < 5
    assert np.all((r.probs_max > 0) & (r.probs_max <= 1))
    # Feedback: one teacher-forced pass over history + the rollout's own outputs
    # reproduces every step (step k is the argmax at frame H-1+k of that sequence).
    full_idx = np.concatenate([idx, r.indices[:, :-1]], axis=1)          # 10 frames
    full_disp = np.concatenate([disp, r.disp[:, :-1]], axis=1)
    out, _ = model.forward(full_idx, full_disp)
    greedy = out["logits"][:, 4:].argmax(-1).transpose(0, 1, 4, 2, 3)
    np.testing.assert_array_equal(greedy, r.indices)
    np.testing.assert_allclose(out["disp"][:, 4:], r.disp, atol=1e-12)


def test_rollout_feeds_back_the_ego_prediction(rng, make_model, make_inputs):
    """Changing the ego head changes later *token* forecasts: its output is an input."""
    model = make_model(rng, max_frames=10)
    idx, disp, _ = make_inputs(rng, B=1, T=5)
    a = rollout(model, idx, disp, steps=3)
    model.params["ego.fc2.b"][...] += 40.0
    b = rollout(model, idx, disp, steps=3)
    np.testing.assert_array_equal(a.indices[:, 0], b.indices[:, 0])   # step 0 sees only history
    assert np.allclose(b.disp[:, 0] - a.disp[:, 0], 40.0 * 2.5)
    out_a, _ = model.forward(np.concatenate([idx, a.indices[:, :1]], 1),
                             np.concatenate([disp, a.disp[:, :1]], 1))
    out_b, _ = model.forward(np.concatenate([idx, a.indices[:, :1]], 1),
                             np.concatenate([disp, b.disp[:, :1]], 1))
    assert not np.allclose(out_a["logits"][:, -1], out_b["logits"][:, -1])


def test_rollout_bad_inputs(rng, make_model, make_inputs):
    model = make_model(rng, max_frames=6)
    idx, disp, _ = make_inputs(rng, T=5)
    with pytest.raises(ValueError, match="max_frames"):
        rollout(model, idx, disp, steps=3)
    with pytest.raises(ValueError, match="steps"):
        rollout(model, idx, disp, steps=0)
    with pytest.raises(ValueError, match="prev_disp"):
        rollout(model, idx, disp[:, :4], steps=1)
    with pytest.raises(ValueError, match="indices"):
        rollout(model, idx[0], disp, steps=1)


def test_arc_composition_is_exact_on_a_circle():
    """Constant speed v and yaw rate w: step chords in each previous frame compose to the
    exact positions in the start frame."""
    v, w, dt, F = 5.0, 0.3, 0.5, 6
    t = np.arange(F + 1) * dt
    pos = np.stack([v / w * np.sin(w * t), v / w * (1 - np.cos(w * t))], -1)   # start frame
    yaw = w * t
    steps = []
    for k in range(1, F + 1):
        d = pos[k] - pos[k - 1]
        c, s = np.cos(yaw[k - 1]), np.sin(yaw[k - 1])
        steps.append([c * d[0] + s * d[1], -s * d[0] + c * d[1]])         # in frame k-1
    steps = np.array(steps)[None]
    np.testing.assert_allclose(arc_heading_change(steps), w * dt, atol=1e-12)
    np.testing.assert_allclose(waypoints_from_steps(steps)[0], pos[1:], atol=1e-12)
    # ignoring rotation is wrong on a curve (a plausible bug this test would catch)
    assert np.abs(waypoints_from_steps(steps, heading="none")[0] - pos[1:]).max() > 0.5


def test_straight_and_standing_still():
    steps = np.array([[[2.0, 0.0], [2.0, 0.0], [0.0, 0.0], [1.0, 0.0]]])
    np.testing.assert_allclose(waypoints_from_steps(steps)[0],
                               [[2, 0], [4, 0], [4, 0], [5, 0]], atol=1e-12)


def test_rotate_into_next_frame():
    # moving (1, 0) in frame c-1, having turned left by 90 degrees into c: in c it is (0, -1)
    np.testing.assert_allclose(rotate_into_next_frame(np.array([[1.0, 0.0]]), np.array([np.pi / 2])),
                               [[0.0, -1.0]], atol=1e-12)
    with pytest.raises(ValueError, match="yaw"):
        rotate_into_next_frame(np.zeros((2, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="non-finite"):
        waypoints_from_steps(np.full((1, 2, 2), np.nan))


@pytest.mark.parametrize("num_scales,num_commands", [(2, 0), (3, 3)])
def test_cached_rollout_equals_recomputing_the_prefix(rng, make_model, make_inputs, num_scales,
                                                      num_commands):
    """WorldModel.infer keeps each attention's keys and values and computes only the
    new frame; it must give the recomputing rollout's tokens and displacements."""
    model = make_model(rng, max_frames=10, num_scales=num_scales, num_commands=num_commands)
    idx, disp, _ = make_inputs(rng, B=2, T=5)
    cmd = rng.integers(0, num_commands, (2, 10)) if num_commands else None
    fast = rollout(model, idx, disp, steps=6, command=cmd)
    slow = rollout(model, idx, disp, steps=6, command=cmd, cached=False)
    np.testing.assert_array_equal(fast.indices, slow.indices)
    np.testing.assert_allclose(fast.disp, slow.disp, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.probs_max, slow.probs_max, rtol=0, atol=1e-12)


def test_infer_in_pieces_equals_one_forward(rng, make_model, make_inputs):
    """Frames given 3 + 1 + 2 at a time through the caches = one teacher-forced pass."""
    model = make_model(rng, max_frames=6)
    idx, disp, _ = make_inputs(rng, B=1, T=6)
    full, _ = model.forward(idx, disp)
    state, logits, moves = None, [], []
    for sl in (slice(0, 3), slice(3, 4), slice(4, 6)):
        out, state = model.infer(idx[:, sl], disp[:, sl], None, state)
        logits.append(out["logits"])
        moves.append(out["disp"])
    assert state["t0"] == 6
    np.testing.assert_allclose(np.concatenate(logits, 1), full["logits"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.concatenate(moves, 1), full["disp"], rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="frames 6..6"):   # past the model's max_frames
        model.infer(idx[:, :1], disp[:, :1], None, state)
