"""Gradchecks of the Img2Occ building blocks: conv-norm-act, encoder, voxel head, anchors."""

import numpy as np
import pytest

from rwref.img2occ.anchors import FREE_CHANNEL, NUM_CHANNELS, AnchorDecoder
from rwref.img2occ.blocks import ConvNormAct, norm_groups
from rwref.img2occ.encoder import ImageEncoder
from rwref.img2occ.voxel_head import DENSITY_BIAS_INIT, NUM_SEM_CLASSES, VoxelHead
from rwref.nn.activations import stable_sigmoid
from rwref.nn.gradcheck import assert_gradcheck_module
from rwref.nn.module import Module


def test_norm_groups():
    assert [norm_groups(c) for c in (1, 2, 4, 8, 16, 32, 6)] == [1, 1, 2, 4, 8, 8, 2]


@pytest.mark.parametrize("dims,shape", [(2, (2, 3, 6, 5)), (3, (1, 3, 4, 3, 2))])
def test_conv_norm_act_gradcheck(rng, dims, shape):
    m = ConvNormAct(rng, dims, 3, 4, 3, 2 if dims == 2 else 1, 1, dtype=np.float64)
    assert_gradcheck_module(m, {"x": rng.standard_normal(shape)})


def test_encoder_gradcheck_and_sizes(rng):
    enc = ImageEncoder(rng, 1, dtype=np.float64)       # widths 1 and 2: few parameters
    x = rng.standard_normal((2, 5, 8, 12))
    f, _ = enc.forward(x)
    assert f.shape == (2, 1, 2, 3)
    assert_gradcheck_module(enc, {"x": x}, tol="model")
    with pytest.raises(ValueError, match="multiples of 4"):
        enc.forward(rng.standard_normal((1, 5, 10, 12)))


class _Head(Module):
    """The voxel head with its three outputs as one tuple (for the gradcheck)."""

    def __init__(self, head):
        super().__init__()
        self.add("h", head)

    def forward(self, x):
        return self.h.forward(x)

    def backward(self, dy, cache):
        d, g = self.h.backward(*dy, cache)
        return d, {"h." + k: v for k, v in g.items()}


def test_voxel_head_gradcheck(rng):
    head = VoxelHead(rng, 2, 2, dtype=np.float64)
    assert head.params["out.b"][0] == DENSITY_BIAS_INIT
    x = rng.standard_normal((1, 2, 3, 4, 3))          # odd sizes exercise the crop
    (d, s, f), _ = head.forward(x)
    assert d.shape == (3, 4, 3) and s.shape == (NUM_SEM_CLASSES, 3, 4, 3) and f.shape == (2, 3, 4, 3)
    assert_gradcheck_module(_Head(head), {"x": x}, tol="model")


class _Anchors(Module):
    def __init__(self, dec, rel, voxel):
        super().__init__()
        self.add("a", dec)
        self.rel, self.voxel = rel, voxel

    def forward(self, density, sem, features):
        return self.a.forward(density, sem, features, self.rel, self.voxel)

    def backward(self, dy, cache):
        d, g = self.a.backward(*dy, cache)
        return d, {"a." + k: v for k, v in g.items()}


def test_anchor_decoder(rng):
    M, Cv = 7, 3
    dec = AnchorDecoder(rng, Cv, 4, dtype=np.float64)
    density, sem = rng.standard_normal(M), rng.standard_normal((M, NUM_SEM_CLASSES))
    feats, rel = rng.standard_normal((M, Cv)), rng.uniform(-20, 20, (M, 3))
    (o, col, sc), _ = dec.forward(density, sem, feats, rel, 0.8)
    # at initialisation the MLP term is zero: the Gaussians are the voxel head's
    np.testing.assert_allclose(o, stable_sigmoid(density))
    np.testing.assert_allclose(col[:, :FREE_CHANNEL].sum(1), 1.0)
    assert col.shape == (M, NUM_CHANNELS) and (col[:, FREE_CHANNEL] == 0).all()
    np.testing.assert_allclose(sc, 0.4)
    dec.params["mlp2.W"][...] = rng.normal(0, 0.5, dec.params["mlp2.W"].shape)
    dec.params["mlp2.b"][...] = rng.normal(0, 0.5, dec.params["mlp2.b"].shape)
    dec.params["log_scale"][...] = rng.normal(0, 0.2, 3)
    (o2, _, _), _ = dec.forward(density, sem, feats, rel, 0.8)
    assert not np.allclose(o2, o)                     # the view now matters
    assert_gradcheck_module(_Anchors(dec, rel, 0.8), {"density": density, "sem": sem,
                                                      "features": feats})
