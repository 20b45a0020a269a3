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
    head.params["out.W"][...] = rng.normal(0, 0.5, head.params["out.W"].shape)
    (d, s, sc, f), _ = head.forward(x)
    assert d.shape == (3, 4, 3) and s.shape == (NUM_SEM_CLASSES, 3, 4, 3) and f.shape == (2, 3, 4, 3)
    assert sc.shape == (3, 3, 4, 3)
    assert_gradcheck_module(_Head(head), {"x": x}, tol="model")


class _Anchors(Module):
    def __init__(self, dec, rel, voxel):
        super().__init__()
        self.add("a", dec)
        self.rel, self.voxel = rel, voxel

    def forward(self, density, sem, scale_logits, features):
        return self.a.forward(density, sem, scale_logits, features, self.rel, self.voxel)

    def backward(self, dy, cache):
        d, g = self.a.backward(*dy, cache)
        return d, {"a." + k: v for k, v in g.items()}


def test_anchor_decoder(rng):
    M, Cv = 7, 3
    dec = AnchorDecoder(rng, Cv, 4, dtype=np.float64)
    density, sem = rng.standard_normal(M), rng.standard_normal((M, NUM_SEM_CLASSES))
    feats, rel = rng.standard_normal((M, Cv)), rng.uniform(-20, 20, (M, 3))
    (o, col, sc), _ = dec.forward(density, sem, np.zeros((M, 3)), feats, rel, 0.8)
    # at initialisation the MLP term is zero: the Gaussians are the voxel head's
    np.testing.assert_allclose(o, stable_sigmoid(density))
    np.testing.assert_allclose(col[:, :FREE_CHANNEL].sum(1), 1.0)
    assert col.shape == (M, NUM_CHANNELS) and (col[:, FREE_CHANNEL] == 0).all()
    np.testing.assert_allclose(sc, np.tile([0.28, 0.28, 0.16], (M, 1)))
    # the per-anchor modifier is bounded: sigma / shared sigma stays within e^(+-1.5)
    (_, _, big), _ = dec.forward(density, sem, np.full((M, 3), 50.0), feats, rel, 0.8)
    np.testing.assert_allclose(big / sc, np.exp(1.5), rtol=1e-6)
    dec.params["mlp2.W"][...] = rng.normal(0, 0.5, dec.params["mlp2.W"].shape)
    dec.params["mlp2.b"][...] = rng.normal(0, 0.5, dec.params["mlp2.b"].shape)
    dec.params["log_scale"][...] = rng.normal(0, 0.2, 3)
    (o2, _, _), _ = dec.forward(density, sem, np.zeros((M, 3)), feats, rel, 0.8)
    assert not np.allclose(o2, o)                     # the view now matters
    assert_gradcheck_module(_Anchors(dec, rel, 0.8), {"density": density, "sem": sem,
                                                      "scale_logits": rng.normal(0, 1, (M, 3)),
                                                      "features": feats})


@pytest.mark.parametrize("dims,shape,stride", [(2, (2, 3, 7, 6), 1), (2, (2, 3, 7, 6), 2),
                                               (3, (1, 3, 5, 4, 3), 1), (3, (1, 3, 5, 4, 3), 2)])
def test_fast_conv_backward_equals_the_shared_one(rng, dims, shape, stride):
    from rwref.img2occ.blocks import conv_backward
    from rwref.nn.conv2d import conv2d_backward, conv2d_forward
    from rwref.nn.conv3d import conv3d_backward, conv3d_forward
    fwd, bwd = (conv2d_forward, conv2d_backward) if dims == 2 else (conv3d_forward, conv3d_backward)
    x = rng.standard_normal(shape)
    W = rng.standard_normal((4, 3) + (3,) * dims)
    y, cache = fwd(x, W, rng.standard_normal(4), stride, 1)
    dy = rng.standard_normal(y.shape)
    ref = bwd(dy, cache)
    dx, dW, db = conv_backward(dy, cache)
    np.testing.assert_allclose(dx, ref.dx, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dW, ref.dW, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(db, ref.db, rtol=1e-12, atol=1e-12)
    assert conv_backward(dy, cache, need_dx=False)[0] is None
