"""Eq. 20 with teacher forcing: values by hand, reduction, masking, gradcheck, bad inputs."""

import numpy as np
import pytest

from rwref.nn.gradcheck import assert_gradcheck
from rwref.world.losses import teacher_forcing, world_loss_backward, world_loss_forward


def _case(rng, B=2, T=3, H=2, W=3, G=2, K=4):
    logits = rng.standard_normal((B, T, H, W, G, K))
    disp = rng.standard_normal((B, T, 2))
    idx = rng.integers(0, K, (B, T, G, H, W))
    tgt = rng.standard_normal((B, T, 2))
    return logits, disp, idx, tgt


def test_value_by_hand():
    """B=1, T'=1, one cell, G=2, K=2: L = CE_0 + CE_1 + lambda |disp - p'|."""
    logits = np.zeros((1, 1, 1, 1, 2, 2))
    logits[0, 0, 0, 0, 0] = [0.0, np.log(3.0)]      # p = (1/4, 3/4), target 1 -> -log(3/4)
    logits[0, 0, 0, 0, 1] = [0.0, 0.0]              # p = (1/2, 1/2) -> log 2
    target = np.array([1, 0]).reshape(1, 1, 2, 1, 1)
    disp = np.array([[[3.0, 4.0]]])
    parts, _ = world_loss_forward(logits, disp, target, np.zeros((1, 1, 2)), lambda_ego=0.5)
    assert np.isclose(parts.per_group[0], -np.log(0.75))
    assert np.isclose(parts.per_group[1], np.log(2.0))
    assert np.isclose(parts.ego, 5.0)
    assert np.isclose(parts.total, -np.log(0.75) + np.log(2.0) + 2.5)


def test_reduction_sums_groups_and_averages_cells_frames_windows(rng):
    logits, disp, idx, tgt = _case(rng)
    parts, _ = world_loss_forward(logits, disp, idx, tgt, lambda_ego=0.0)
    z = logits - logits.max(-1, keepdims=True)
    logp = z - np.log(np.exp(z).sum(-1, keepdims=True))
    ce = np.zeros(logits.shape[:-1])
    for b, t, h, w, g in np.ndindex(ce.shape):
        ce[b, t, h, w, g] = -logp[b, t, h, w, g, idx[b, t, g, h, w]]
    assert np.isclose(parts.tokens, ce.mean(axis=(0, 1, 2, 3)).sum())
    # doubling the grid (the same cells twice) leaves the loss unchanged: a mean, not a sum
    p2, _ = world_loss_forward(np.concatenate([logits, logits], 2), disp,
                               np.concatenate([idx, idx], 3), tgt, lambda_ego=0.0)
    assert np.isclose(p2.tokens, parts.tokens)


def test_teacher_forcing_targets_are_the_next_frame(rng):
    """Inputs are frames 0..T-2, targets 1..T-1: a model copying its input frame is not
    rewarded, one predicting the next frame is."""
    B, T, H, W, G, K = 1, 4, 2, 2, 1, 3
    idx = rng.integers(0, K, (B, T, G, H, W))
    disp = rng.standard_normal((B, T, 2))
    valid = np.ones((B, T), bool)
    valid[0, 0] = False
    inp, tgt = teacher_forcing(idx, disp, valid)
    np.testing.assert_array_equal(inp["indices"], idx[:, :3])
    np.testing.assert_array_equal(tgt["indices"], idx[:, 1:])
    np.testing.assert_array_equal(inp["prev_disp"][0, 0], [0.0, 0.0])   # unknown: fed as 0
    np.testing.assert_array_equal(tgt["disp"], disp[:, 1:])
    assert tgt["valid"].all()
    eye = np.eye(K) * 50
    one_hot = lambda k: eye[k].transpose(0, 1, 3, 4, 2, 5)               # noqa: E731
    d = np.zeros((B, T - 1, 2))
    good, _ = world_loss_forward(one_hot(tgt["indices"]), d, tgt["indices"], d)
    copy, _ = world_loss_forward(one_hot(inp["indices"]), d, tgt["indices"], d)
    assert good.tokens < 1e-15 and copy.tokens > 1.0
    with pytest.raises(ValueError, match="T >= 2"):
        teacher_forcing(idx[:, :1], disp[:, :1])


def test_gradcheck(rng):
    logits, disp, idx, tgt = _case(rng)

    def fwd(logits, disp):
        parts, c = world_loss_forward(logits, disp, idx, tgt, lambda_ego=0.7)
        return parts.total, c

    def bwd(dl, c):
        return world_loss_backward(dl, c)
    assert_gradcheck(fwd, bwd, {"logits": logits, "disp": disp})


def test_target_valid_masks_displacements(rng):
    logits, disp, idx, tgt = _case(rng, B=2, T=3)
    valid = np.ones((2, 3), bool)
    valid[1, 1] = False
    parts, c = world_loss_forward(logits, disp, idx, tgt, target_valid=valid)
    keep = [disp[b, t] - tgt[b, t] for b in range(2) for t in range(3) if valid[b, t]]
    assert np.isclose(parts.ego, np.mean([np.linalg.norm(k) for k in keep]))
    d = world_loss_backward(1.0, c)
    assert np.all(d["ddisp"][1, 1] == 0) and np.all(d["ddisp"][0] != 0)
    p0, c0 = world_loss_forward(logits, disp, idx, tgt, target_valid=np.zeros((2, 3), bool))
    assert p0.ego == 0.0 and np.all(world_loss_backward(1.0, c0)["ddisp"] == 0)


def test_bad_inputs(rng):
    logits, disp, idx, tgt = _case(rng)
    with pytest.raises(ValueError, match="target_indices"):
        world_loss_forward(logits, disp, idx[:, :, :1], tgt)
    with pytest.raises(ValueError, match="outside"):
        world_loss_forward(logits, disp, idx + 4, tgt)
    with pytest.raises(ValueError, match="lambda_ego"):
        world_loss_forward(logits, disp, idx, tgt, lambda_ego=-1.0)
    with pytest.raises(ValueError, match="disp"):
        world_loss_forward(logits, disp[:, :2], idx, tgt)
    with pytest.raises(ValueError, match="target_valid"):
        world_loss_forward(logits, disp, idx, tgt, target_valid=np.ones((2, 2), bool))
