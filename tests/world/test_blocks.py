"""The world model's building blocks: float64 gradchecks on every entry, layouts, parity."""

import numpy as np
import pytest

from rwref.nn.gradcheck import assert_gradcheck_module
from rwref.world.block import FeedForward, TemporalBlock
from rwref.world.ego import EgoBranch
from rwref.world.embedding import DISP_SCALE, EgoInput, TokenEmbedding, lookup_codes
from rwref.world.layout import crop_to, from_maps, from_sequences, pad_from, to_maps, to_sequences
from rwref.world.scales import Downsample, SpatialMix, UpMerge, scale_sizes
from rwref.world.subworld import SubWorldModel
from rwref.world.temporal_mha import TemporalSelfAttention

F64 = np.float64


def test_temporal_self_attention_gradcheck(rng, one_thread):
    m = TemporalSelfAttention(rng, 4, 2, dtype=F64)
    assert_gradcheck_module(m, {"x": rng.standard_normal((3, 5, 4))})


def test_feed_forward_gradcheck(rng):
    m = FeedForward(rng, 3, mult=2, dtype=F64)
    assert_gradcheck_module(m, {"u": rng.standard_normal((2, 4, 3))})


def test_temporal_block_gradcheck(rng, one_thread):
    m = TemporalBlock(rng, 4, 2, ffn_mult=2, dtype=F64)
    assert_gradcheck_module(m, {"x": rng.standard_normal((2, 4, 4))}, tol="model")


def test_subworld_gradcheck(rng, one_thread):
    m = SubWorldModel(rng, 4, 2, num_blocks=2, ffn_mult=1, dtype=F64)
    assert_gradcheck_module(m, {"x": rng.standard_normal((1, 3, 2, 2, 4))}, tol="model")


@pytest.mark.parametrize("cls", [SpatialMix, Downsample])
def test_spatial_gradcheck(rng, cls):
    m = cls(rng, 2, dtype=F64)
    assert_gradcheck_module(m, {"x": rng.standard_normal((1, 2, 5, 3, 2))})


def test_upmerge_gradcheck_odd_grid(rng):
    # skip 5x3 with coarse 3x2: the x2 upsample is 6x4 and gets cropped (the 25 -> 13 case)
    m = UpMerge(rng, 2, dtype=F64)
    assert_gradcheck_module(m, {"coarse": rng.standard_normal((1, 2, 3, 2, 2)),
                                "skip": rng.standard_normal((1, 2, 5, 3, 2))})


def test_ego_branch_gradcheck(rng, one_thread):
    m = EgoBranch(rng, 4, 2, num_blocks=1, max_frames=4, ffn_mult=1, dtype=F64)
    assert_gradcheck_module(m, {"e_ego": rng.standard_normal((2, 3, 4)),
                                "z_coarse": rng.standard_normal((2, 3, 2, 2, 4)),
                                "prev_disp": rng.standard_normal((2, 3, 2))}, tol="model")


def test_token_embedding_gradcheck_and_lookup(rng):
    cb = rng.standard_normal((2, 5, 3))
    m = TokenEmbedding(rng, cb, 4, max_frames=4, dtype=F64)
    idx = rng.integers(0, 5, (2, 3, 2, 2, 2))
    assert_gradcheck_module(m, {"indices": idx})
    e = lookup_codes(idx, cb)
    # cell (b, t, h, w) = [C_0[k_0] ; C_1[k_1]]
    np.testing.assert_array_equal(e[1, 2, 0, 1], np.concatenate([cb[0, idx[1, 2, 0, 0, 1]],
                                                                cb[1, idx[1, 2, 1, 0, 1]]]))
    # the time embedding of frame 3 is unused with T = 3: zero gradient, not garbage
    _, c = m.forward(idx)
    _, g = m.backward(np.ones((2, 3, 2, 2, 4)), c)
    assert np.all(g["time"][3] == 0) and np.all(g["time"][:3] == 8)


def test_ego_input_gradcheck_and_command(rng):
    m = EgoInput(rng, 4, num_commands=3, dtype=F64)
    cmd = rng.integers(0, 3, (2, 3))
    assert_gradcheck_module(m, {"prev_disp": rng.standard_normal((2, 3, 2)), "command": cmd})
    u = m.features(np.full((1, 1, 2), DISP_SCALE), np.array([[2]]))
    np.testing.assert_array_equal(u[0, 0], [1.0, 1.0, 0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="command"):
        m.forward(rng.standard_normal((2, 3, 2)))
    with pytest.raises(ValueError, match="command"):
        m.forward(rng.standard_normal((2, 3, 2)), np.full((2, 3), 3))


def test_layouts_are_inverse_permutations_and_adjoints(rng):
    x = rng.standard_normal((2, 3, 4, 5, 6))
    s = to_sequences(x)
    assert s.shape == (2 * 4 * 5, 3, 6)
    np.testing.assert_array_equal(s[(1 * 4 + 2) * 5 + 3, 1], x[1, 1, 2, 3])   # row = (b H + h) W + w
    np.testing.assert_array_equal(from_sequences(s, 2, 4, 5), x)
    m = to_maps(x)
    np.testing.assert_array_equal(m[1 * 3 + 2, :, 1, 4], x[1, 2, 1, 4])           # image = b T + t
    np.testing.assert_array_equal(from_maps(m, 2, 3), x)
    # adjoint: <crop(a), b> = <a, pad(b)>
    a, b = rng.standard_normal((2, 3, 6, 4)), rng.standard_normal((2, 3, 5, 3))
    assert np.isclose(np.sum(crop_to(a, 5, 3) * b), np.sum(a * pad_from(b, 6, 4)))
    np.testing.assert_array_equal(crop_to(a, 5, 3), a[:, :, :5, :3])            # top-left corner


def test_scale_sizes():
    assert scale_sizes(25, 25, 2) == [(25, 25), (13, 13)]
    assert scale_sizes(50, 50, 3) == [(50, 50), (25, 25), (13, 13)]
    assert scale_sizes(4, 4, 3) == [(4, 4), (2, 2), (1, 1)]


def test_downsample_upmerge_shapes(rng):
    x = rng.standard_normal((1, 2, 25, 25, 4)).astype(np.float32)
    d = Downsample(rng, 4)
    y, _ = d.forward(x)
    assert y.shape == (1, 2, 13, 13, 4) and y.dtype == np.float32
    u, _ = UpMerge(rng, 4).forward(y, x)
    assert u.shape == x.shape


def test_block_kernel_parity(rng):
    """The Numba kernel and its NumPy twin give the same block, forward and backward."""
    a = TemporalBlock(np.random.default_rng(1), 8, 2, dtype=F64)
    b = TemporalBlock(np.random.default_rng(1), 8, 2, kernel="numpy", dtype=F64)
    x = rng.standard_normal((5, 6, 8))
    ya, ca = a.forward(x)
    yb, cb = b.forward(x)
    np.testing.assert_allclose(ya, yb, rtol=1e-12, atol=1e-12)
    dy = rng.standard_normal(ya.shape)
    (da, ga), (db, gb) = a.backward(dy, ca), b.backward(dy, cb)
    np.testing.assert_allclose(da["dx"], db["dx"], rtol=1e-10, atol=1e-12)
    for k in ga:
        np.testing.assert_allclose(ga[k], gb[k], rtol=1e-10, atol=1e-12)


def test_block_is_causal_and_attention_is_per_sequence(rng):
    m = TemporalBlock(rng, 4, 2, dtype=F64)
    x = rng.standard_normal((3, 5, 4))
    y, c = m.forward(x)
    x2 = x.copy()
    x2[:, 3:] += 5.0                     # change frames 3, 4
    x2[2] += 1.0                         # and all of sequence 2
    y2, _ = m.forward(x2)
    np.testing.assert_allclose(y2[:2, :3], y[:2, :3], atol=1e-13)
    assert not np.allclose(y2[:, 3:], y[:, 3:])
    P = c.attn.attn.P                    # (S, Hd, T, T)
    assert np.all(np.triu(P, 1) == 0)
    np.testing.assert_allclose(P.sum(-1), 1.0, atol=1e-12)


def test_block_rejects_bad_inputs(rng):
    m = TemporalBlock(rng, 4, 2)
    with pytest.raises(ValueError, match="x"):
        m.forward(np.zeros((2, 3, 5), np.float32))
    with pytest.raises(ValueError, match="non-finite"):
        m.forward(np.full((2, 3, 4), np.nan, np.float32))
    with pytest.raises(ValueError, match="multiple of heads"):
        TemporalSelfAttention(rng, 5, 2)
    with pytest.raises(ValueError, match="kernel"):
        TemporalSelfAttention(rng, 4, 2, kernel="cuda")
