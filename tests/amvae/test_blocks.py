"""The trunk's blocks: residual block, down/up sampling, spatial attention, encoder, decoder."""

import numpy as np
import pytest

from rwref.amvae.decoder import Decoder2D
from rwref.amvae.encoder import Encoder2D, level_channels
from rwref.amvae.resample import Downsample, Upsample, crop_backward, crop_forward, level_sizes
from rwref.amvae.resblock import ResBlock, norm_groups_for
from rwref.amvae.spatial_attention import SpatialAttention
from rwref.nn.gradcheck import assert_gradcheck_module


def _randomise(module, rng):
    """Non-trivial norms (gamma != 1, beta != 0) so their gradients are exercised too."""
    for k, v in module.params.items():
        module.params[k] = v + 0.3 * rng.standard_normal(v.shape)
    return module


def test_level_sizes_use_ceil():
    assert level_sizes((100, 100), 3) == [(100, 100), (50, 50), (25, 25), (13, 13)]
    assert level_channels((32, 64), 0) == 32 and level_channels((32, 64), 5) == 64
    assert norm_groups_for(12, 8) == 4 and norm_groups_for(3, 8) == 1


@pytest.mark.parametrize("c_in,c_out", [(2, 2), (2, 4)])
def test_resblock_gradcheck(rng, c_in, c_out):
    block = _randomise(ResBlock(rng, c_in, c_out, max_groups=2, dtype=np.float64), rng)
    x = rng.standard_normal((2, c_in, 3, 4))
    assert ("skip.W" in block.params) == (c_in != c_out)
    assert_gradcheck_module(block, {"x": x})


def test_resblock_identity_skip_is_added():
    """With both convs zero the block is exactly its skip path."""
    rng = np.random.default_rng(0)
    block = ResBlock(rng, 2, 2, dtype=np.float64)
    block.params["conv2.W"][...] = 0
    x = rng.standard_normal((1, 2, 3, 3))
    y, _ = block.forward(x)
    np.testing.assert_array_equal(y, x)


def test_down_and_up_gradcheck_odd_size(rng):
    down = _randomise(Downsample(rng, 2, dtype=np.float64), rng)
    x = rng.standard_normal((1, 2, 5, 4))
    y, _ = down.forward(x)
    assert y.shape == (1, 2, 3, 2)
    assert_gradcheck_module(down, {"x": x})
    up = _randomise(Upsample(rng, 2, dtype=np.float64), rng)
    s = rng.standard_normal((1, 2, 3, 2))
    out, _ = up.forward(s, (5, 4))
    assert out.shape == (1, 2, 5, 4)

    class Fixed:                      # out_hw is not an array: bind it
        params = up.params
        forward = staticmethod(lambda x: up.forward(x, (5, 4)))
        backward = staticmethod(up.backward)
    assert_gradcheck_module(Fixed, {"x": s})


def test_crop_adjoint(rng):
    x = rng.standard_normal((1, 2, 6, 4))
    dy = rng.standard_normal((1, 2, 5, 3))
    # <crop(x), dy> == <x, crop^T(dy)>
    assert np.sum(crop_forward(x, (5, 3)) * dy) == pytest.approx(np.sum(x * crop_backward(dy, (6, 4))))


def test_spatial_attention_gradcheck(rng):
    att = _randomise(SpatialAttention(rng, 2, max_groups=2, dtype=np.float64), rng)
    assert_gradcheck_module(att, {"x": rng.standard_normal((2, 2, 2, 3))})


def test_encoder_decoder_shapes_and_gradcheck(rng):
    # two levels (odd sizes: the decoder crops 4 -> 3 and 6 -> 5), widths 1 -> 2 (1x1 skips)
    enc = _randomise(Encoder2D(rng, 4, (1, 2), n_down=2, latent_channels=2, attention=True,
                               max_groups=1, dtype=np.float64), rng)
    x = rng.standard_normal((1, 4, 5, 6))
    s, _ = enc.forward(x)
    assert s.shape == (1, 2, 2, 2)
    assert_gradcheck_module(enc, {"x": x}, tol="model")
    dec = _randomise(Decoder2D(rng, 2, (1, 2), n_down=2, out_channels=4, attention=True,
                               max_groups=1, dtype=np.float64), rng)
    f, _ = dec.forward(s, (5, 6))
    assert f.shape == (1, 4, 5, 6)

    class Fixed:
        params = dec.params
        forward = staticmethod(lambda s: dec.forward(s, (5, 6)))
        backward = staticmethod(dec.backward)
    assert_gradcheck_module(Fixed, {"s": s}, tol="model")
    with pytest.raises(ValueError, match="latent grid"):
        dec.forward(s, (9, 9))
