"""Stage-2 training on the synthetic moving-token task: it learns, beats copy, resumes exactly."""

import numpy as np
import pytest

from rwref.world.model import WorldModel, WorldModelSpec
from rwref.world.rollout import rollout
from rwref.world.synthetic import LookupDecoder, copy_last_accuracy, moving_token_windows
from rwref.world.train import teacher_forced_accuracy, train_world
from rwref.world.windows import TrainingWindows


def _task(seed, n):
    st = moving_token_windows(np.random.default_rng(seed), n, 6, grid=(6, 6), codes=8)
    return st, TrainingWindows(st.indices, st.prev_disp, st.valid)


@pytest.mark.slow
def test_learns_the_shift_and_beats_copy_last_frame(one_thread):
    train_st, train = _task(0, 64)
    test_st, test = _task(1, 16)
    # both share codebooks only if drawn alike: use the training codebooks everywhere
    spec = WorldModelSpec(dim=16, heads=2, blocks_per_scale=1, num_scales=2, ffn_mult=2,
                          max_frames=6)
    model = WorldModel(np.random.default_rng(2), train_st.codebooks, spec)
    before = teacher_forced_accuracy(model, test)
    history, _ = train_world(model, train, 80, 5e-3, 1.0, np.random.default_rng(3),
                             batch_size=4, progress=False)
    after = teacher_forced_accuracy(model, test)
    copy = copy_last_accuracy(test_st.indices)
    assert np.mean(history[-10:]) < 0.5 * np.mean(history[:10])
    assert after["token_accuracy"] > copy + 0.15, (after, copy)
    assert after["token_accuracy"] > before["token_accuracy"] + 0.5
    assert after["ego_l2"] < 0.05            # metres; constant velocity is learnt
    # and a rollout from 3 frames forecasts the shift: better than repeating the last frame
    r = rollout(model, test_st.indices[:, :3], test_st.prev_disp[:, :3].astype(np.float32), 3)
    truth = test_st.indices[:, 3:]
    assert (r.indices == truth).mean() > (test_st.indices[:, 2:3] == truth).mean() + 0.1
    occ = LookupDecoder(2).decode_indices(r.indices[:, 0])
    assert occ.shape == (16, 12, 12, 4)


def test_loss_goes_down_quickly(one_thread):
    st, train = _task(0, 16)
    spec = WorldModelSpec(dim=8, heads=2, blocks_per_scale=1, num_scales=2, ffn_mult=1,
                          max_frames=6)
    model = WorldModel(np.random.default_rng(2), st.codebooks, spec)
    history, _ = train_world(model, train, 25, 1e-2, 1.0, np.random.default_rng(3),
                             batch_size=2, progress=False)
    assert np.mean(history[-5:]) < 0.8 * np.mean(history[:5])


def test_resume_is_exact(tmp_path, one_thread):
    st, train = _task(0, 8)
    spec = WorldModelSpec(dim=8, heads=2, blocks_per_scale=1, ffn_mult=1, max_frames=6)

    def run(ckpt, stop_after=None):
        model = WorldModel(np.random.default_rng(2), st.codebooks, spec)
        h, _ = train_world(model, train, 6, 3e-3, 1.0, np.random.default_rng(3), batch_size=2,
                           checkpoint_path=ckpt, checkpoint_every=2, progress=False,
                           meta={"model": "world"}, stop_after=stop_after)
        return h, model
    full, m_full = run(str(tmp_path / "a.npz"))
    run(str(tmp_path / "b.npz"), stop_after=3)         # "interrupted" after 3 steps
    resumed, m_res = run(str(tmp_path / "b.npz"))
    assert len(resumed) == 6
    np.testing.assert_array_equal(np.array(resumed), np.array(full))
    for k in m_full.params:
        np.testing.assert_array_equal(m_res.params[k], m_full.params[k])


def test_training_windows_validation():
    with pytest.raises(ValueError, match="indices"):
        TrainingWindows(np.zeros((2, 3, 1, 2, 2)), np.zeros((2, 3, 2)), np.ones((2, 3), bool))
    with pytest.raises(ValueError, match="prev_disp"):
        TrainingWindows(np.zeros((2, 3, 1, 2, 2), int), np.zeros((2, 4, 2)), np.ones((2, 3), bool))
    with pytest.raises(ValueError, match="frames"):
        TrainingWindows(np.zeros((2, 1, 1, 2, 2), int), np.zeros((2, 1, 2)), np.ones((2, 1), bool))


def test_synthetic_task_is_the_shift():
    st = moving_token_windows(np.random.default_rng(5), 4, 5, grid=(6, 3), codes=6, speeds=(1,))
    np.testing.assert_array_equal(st.indices[:, 1:, :, :-1], st.indices[:, :-1, :, 1:])
    np.testing.assert_allclose(st.prev_disp[..., 0], 2.5)
    still = moving_token_windows(np.random.default_rng(5), 2, 4, speeds=(0,))
    assert copy_last_accuracy(still.indices) == 1.0
