import numpy as np
import pytest

from rwref.nn.conv2d import conv2d_backward, conv2d_forward
from rwref.nn.conv_transpose2d import (ConvTranspose2d, conv_transpose2d_backward,
                                       conv_transpose2d_forward)
from rwref.nn.gradcheck import assert_gradcheck, assert_gradcheck_module


def _pair(v):
    return (v, v) if isinstance(v, int) else tuple(v)


def naive_conv_transpose2d(x, W, b, stride, padding, output_padding):
    """Every input pixel paints x * W[c_in] onto the output, s pixels apart (loops)."""
    (sh, sw), (ph, pw), (oh, ow) = _pair(stride), _pair(padding), _pair(output_padding)
    B, C_in, H, Wd = x.shape
    _, C_out, kh, kw = W.shape
    Ho, Wo = (H - 1) * sh - 2 * ph + kh + oh, (Wd - 1) * sw - 2 * pw + kw + ow
    full = np.zeros((B, C_out, Ho + 2 * ph + kh, Wo + 2 * pw + kw))   # room for the halo
    for n in range(B):
        for c in range(C_in):
            for h in range(H):
                for w in range(Wd):
                    full[n, :, sh * h:sh * h + kh, sw * w:sw * w + kw] += x[n, c, h, w] * W[c]
    y = full[:, :, ph:ph + Ho, pw:pw + Wo]
    return y + (b[None, :, None, None] if b is not None else 0.0)


# (B, C_in, C_out, H, W, kh, kw, stride, padding, output_padding)
CONFIGS = [
    (1, 1, 1, 2, 2, 2, 2, 1, 0, 0),
    (2, 3, 2, 4, 3, 3, 3, 2, 1, 1),
    (1, 2, 3, 3, 4, 3, 2, (2, 1), (0, 1), (1, 0)),
    (2, 2, 2, 3, 3, 4, 4, 2, 2, 0),
    (1, 3, 1, 5, 2, 1, 3, 1, (0, 1), 0),
]


def _make(rng, cfg, dtype=np.float64):
    B, C_in, C_out, H, Wd, kh, kw, stride, padding, output_padding = cfg
    x = rng.standard_normal((B, C_in, H, Wd)).astype(dtype)
    W = rng.standard_normal((C_in, C_out, kh, kw)).astype(dtype)
    b = rng.standard_normal(C_out).astype(dtype)
    return x, W, b, stride, padding, output_padding


def test_hand_computed():
    x = np.array([[[[1.0, 2.0], [3.0, 4.0]]]])
    W = np.array([[[[1.0, 2.0], [3.0, 4.0]]]])
    y, _ = conv_transpose2d_forward(x, W)
    assert np.array_equal(y[0, 0], [[1.0, 4.0, 4.0], [6.0, 20.0, 16.0], [9.0, 24.0, 16.0]])
    # stride 2 = kernel size: patches tile the output without overlap
    y2, _ = conv_transpose2d_forward(x, W, stride=2)
    assert np.array_equal(y2[0, 0], np.kron(x[0, 0], W[0, 0]))


@pytest.mark.parametrize("cfg", CONFIGS)
def test_matches_naive_loops(rng, cfg):
    x, W, b, stride, padding, op = _make(rng, cfg)
    y, _ = conv_transpose2d_forward(x, W, b, stride, padding, op)
    assert np.allclose(y, naive_conv_transpose2d(x, W, b, stride, padding, op),
                       rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("cfg", CONFIGS)
def test_adjoint_of_conv2d(rng, cfg):
    # <conv2d(z, W), x> == <z, conv_transpose2d(x, W)> for the same W.
    x, W, _, stride, padding, op = _make(rng, cfg)
    y, _ = conv_transpose2d_forward(x, W, None, stride, padding, op)
    z = rng.standard_normal(y.shape)
    cz, _ = conv2d_forward(z, W, None, stride, padding)
    assert cz.shape == x.shape
    assert np.isclose(np.sum(cz * x), np.sum(z * y), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("cfg", CONFIGS)
def test_forward_is_conv2d_input_gradient(rng, cfg):
    # Bit-for-bit: the transposed conv *is* conv2d's dx map.
    x, W, _, stride, padding, op = _make(rng, cfg)
    y, _ = conv_transpose2d_forward(x, W, None, stride, padding, op)
    _, cache = conv2d_forward(np.zeros(y.shape), W, None, stride, padding)
    assert np.array_equal(conv2d_backward(x, cache).dx, y)


@pytest.mark.parametrize("cfg", CONFIGS)
def test_gradcheck(rng, cfg):
    x, W, b, stride, padding, op = _make(rng, cfg)
    assert_gradcheck(lambda x, W, b: conv_transpose2d_forward(x, W, b, stride, padding, op),
                     conv_transpose2d_backward, dict(x=x, W=W, b=b))


def test_gradcheck_without_bias(rng):
    x, W, _, stride, padding, op = _make(rng, CONFIGS[1])
    assert_gradcheck(lambda x, W: conv_transpose2d_forward(x, W, None, stride, padding, op),
                     conv_transpose2d_backward, dict(x=x, W=W))


def test_output_size():
    # H_out = (H - 1) s - 2 p + k + op (PyTorch's formula)
    y, _ = conv_transpose2d_forward(np.ones((1, 1, 5, 4)), np.ones((1, 2, 3, 4)), stride=(2, 3),
                                    padding=(1, 0), output_padding=(1, 2))
    assert y.shape == (1, 2, 4 * 2 - 2 + 3 + 1, 3 * 3 + 4 + 2)


def test_module_gradcheck(rng):
    up = ConvTranspose2d(rng, 3, 2, 4, stride=2, padding=1).astype(np.float64)
    up.params["b"] = rng.standard_normal(2)
    assert_gradcheck_module(up, dict(x=rng.standard_normal((2, 3, 3, 2))))
    assert up.params["W"].shape == (3, 2, 4, 4)


def test_module_doubles_size(rng):
    up = ConvTranspose2d(rng, 4, 2, 4, stride=2, padding=1)
    y, _ = up.forward(rng.standard_normal((1, 4, 5, 6)).astype(np.float32))
    assert y.shape == (1, 2, 10, 12) and y.dtype == np.float32


def test_float32_in_float32_out(rng):
    x, W, b, stride, padding, op = _make(rng, CONFIGS[1], np.float32)
    y, cache = conv_transpose2d_forward(x, W, b, stride, padding, op)
    g = conv_transpose2d_backward(np.ones_like(y), cache)
    assert y.dtype == g.dx.dtype == g.dW.dtype == g.db.dtype == np.float32
    y64, _ = conv_transpose2d_forward(x.astype(np.float64), W.astype(np.float64),
                                      b.astype(np.float64), stride, padding, op)
    assert np.allclose(y, y64, rtol=1e-5, atol=1e-5)


def test_bad_inputs(rng):
    W = rng.standard_normal((3, 2, 3, 3))
    with pytest.raises(ValueError, match=r"x: axis 1 \(C_in\) has size 2"):
        conv_transpose2d_forward(np.zeros((1, 2, 4, 4)), W)
    with pytest.raises(ValueError, match=r"x: expected 4 dims"):
        conv_transpose2d_forward(np.zeros((3, 4, 4)), W)
    bad = np.zeros((1, 3, 4, 4))
    bad[0, 0, 3, 1] = np.nan
    with pytest.raises(ValueError, match=r"x: non-finite value nan at index \(0, 0, 3, 1\)"):
        conv_transpose2d_forward(bad, W)
    with pytest.raises(ValueError, match=r"output_padding .* must be smaller than stride"):
        conv_transpose2d_forward(np.zeros((1, 3, 4, 4)), W, stride=2, output_padding=2)
    with pytest.raises(ValueError, match=r"output size .* is empty"):
        conv_transpose2d_forward(np.zeros((1, 3, 1, 1)), W, padding=2)
    with pytest.raises(ValueError, match=r"b: axis 0 \(C_out\)"):
        conv_transpose2d_forward(np.zeros((1, 3, 4, 4)), W, np.zeros(3))
    _, cache = conv_transpose2d_forward(np.zeros((1, 3, 4, 4)), W)
    with pytest.raises(ValueError, match=r"dy: axis 2 has size 4, expected 6"):
        conv_transpose2d_backward(np.zeros((1, 2, 4, 6)), cache)
