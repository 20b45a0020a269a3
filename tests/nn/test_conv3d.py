import numpy as np
import pytest

from rwref.nn.conv2d import conv2d_forward
from rwref.nn.conv3d import Conv3d, conv3d_backward, conv3d_forward
from rwref.nn.gradcheck import assert_gradcheck, assert_gradcheck_module


def _triple(v):
    return (v, v, v) if isinstance(v, int) else tuple(v)


def _padded(x, pad):
    B, C = x.shape[:2]
    xp = np.zeros((B, C) + tuple(S + 2 * p for S, p in zip(x.shape[2:], pad)))
    xp[(slice(None), slice(None)) + tuple(slice(p, p + S) for p, S in zip(pad, x.shape[2:]))] = x
    return xp


def naive_conv3d(x, W, b, stride, padding):
    """Direct loops over every output voxel."""
    s, p = _triple(stride), _triple(padding)
    xp = _padded(x, p)
    k = W.shape[2:]
    out = tuple((S + 2 * pp - kk) // ss + 1 for S, pp, kk, ss in zip(x.shape[2:], p, k, s))
    y = np.zeros((x.shape[0], W.shape[0]) + out)
    for n, o, i, j, l in np.ndindex(*y.shape):
        patch = xp[n, :, s[0] * i:s[0] * i + k[0], s[1] * j:s[1] * j + k[1],
                   s[2] * l:s[2] * l + k[2]]
        y[n, o, i, j, l] = np.sum(W[o] * patch) + (b[o] if b is not None else 0.0)
    return y


def naive_conv3d_backward(dy, x, W, stride, padding):
    s, p = _triple(stride), _triple(padding)
    xp = _padded(x, p)
    k = W.shape[2:]
    dxp, dW = np.zeros_like(xp), np.zeros_like(W)
    for n, o, i, j, l in np.ndindex(*dy.shape):
        win = (n, slice(None), slice(s[0] * i, s[0] * i + k[0]), slice(s[1] * j, s[1] * j + k[1]),
               slice(s[2] * l, s[2] * l + k[2]))
        dxp[win] += dy[n, o, i, j, l] * W[o]
        dW[o] += dy[n, o, i, j, l] * xp[win]
    crop = tuple(slice(pp, pp + S) for pp, S in zip(p, x.shape[2:]))
    return dxp[(slice(None), slice(None)) + crop], dW, dy.sum(axis=(0, 2, 3, 4))


# (B, C, C_out, (X, Y, Z), kernel, stride, padding)
CONFIGS = [
    (1, 1, 1, (3, 3, 3), (2, 2, 2), 1, 0),
    (2, 2, 3, (5, 4, 3), (3, 3, 2), 2, 1),
    (1, 3, 2, (4, 5, 3), (3, 1, 2), (2, 1, 2), (1, 0, 2)),
    (2, 2, 1, (3, 4, 5), (1, 2, 3), 1, (0, 1, 1)),
]


def _make(rng, cfg, dtype=np.float64):
    B, C, C_out, S, k, stride, padding = cfg
    x = rng.standard_normal((B, C) + S).astype(dtype)
    W = rng.standard_normal((C_out, C) + k).astype(dtype)
    b = rng.standard_normal(C_out).astype(dtype)
    return x, W, b, stride, padding


def test_hand_computed():
    # 2x2x2 kernel with weights 1..8 on a 2x2x3 volume 0..11 (no padding): two outputs.
    x = np.arange(12.0).reshape(1, 1, 2, 2, 3)
    W = np.arange(1.0, 9.0).reshape(1, 1, 2, 2, 2)
    y, cache = conv3d_forward(x, W)
    first = x[0, 0, :, :, 0:2]
    second = x[0, 0, :, :, 1:3]
    assert y.shape == (1, 1, 1, 1, 2)
    # x[0, 0, :, :, 0:2] = [[[0, 1], [3, 4]], [[6, 7], [9, 10]]] against W = 1..8
    assert y[0, 0, 0, 0, 0] == np.sum(W[0, 0] * first) == 0 + 2 + 9 + 16 + 30 + 42 + 63 + 80
    assert y[0, 0, 0, 0, 1] == np.sum(W[0, 0] * second)
    g = conv3d_backward(np.array([1.0, 2.0]).reshape(1, 1, 1, 1, 2), cache)
    assert np.array_equal(g.dW[0, 0], first + 2 * second)
    expected_dx = np.zeros((2, 2, 3))
    expected_dx[:, :, 0:2] += W[0, 0]
    expected_dx[:, :, 1:3] += 2 * W[0, 0]
    assert np.array_equal(g.dx[0, 0], expected_dx)


@pytest.mark.parametrize("cfg", CONFIGS)
def test_matches_naive_loops(rng, cfg):
    x, W, b, stride, padding = _make(rng, cfg)
    y, cache = conv3d_forward(x, W, b, stride, padding)
    assert np.allclose(y, naive_conv3d(x, W, b, stride, padding), rtol=1e-12, atol=1e-12)
    dy = rng.standard_normal(y.shape)
    g = conv3d_backward(dy, cache)
    dx, dW, db = naive_conv3d_backward(dy, x, W, stride, padding)
    assert np.allclose(g.dx, dx, rtol=1e-12, atol=1e-12)
    assert np.allclose(g.dW, dW, rtol=1e-12, atol=1e-12)
    assert np.allclose(g.db, db, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("cfg", CONFIGS)
def test_gradcheck(rng, cfg):
    x, W, b, stride, padding = _make(rng, cfg)
    assert_gradcheck(lambda x, W, b: conv3d_forward(x, W, b, stride, padding), conv3d_backward,
                     dict(x=x, W=W, b=b))


def test_gradcheck_without_bias(rng):
    x, W, _, stride, padding = _make(rng, CONFIGS[2])
    assert_gradcheck(lambda x, W: conv3d_forward(x, W, None, stride, padding), conv3d_backward,
                     dict(x=x, W=W))


def test_reduces_to_conv2d(rng):
    # A kernel of depth 1 on a volume of depth 1 is a 2D convolution.
    x = rng.standard_normal((2, 3, 6, 5, 1))
    W = rng.standard_normal((4, 3, 3, 2, 1))
    y3, _ = conv3d_forward(x, W, None, (2, 1, 1), (1, 0, 0))
    y2, _ = conv2d_forward(x[..., 0], W[..., 0], None, (2, 1), (1, 0))
    assert np.allclose(y3[..., 0], y2, rtol=1e-13, atol=1e-13)


def test_module_gradcheck(rng):
    conv = Conv3d(rng, 2, 3, (2, 3, 1), stride=(1, 2, 1), padding=(1, 1, 0)).astype(np.float64)
    conv.params["b"] = rng.standard_normal(3)
    assert_gradcheck_module(conv, dict(x=rng.standard_normal((2, 2, 3, 4, 2))))
    assert set(conv.params) == {"W", "b"} and conv.params["W"].shape == (3, 2, 2, 3, 1)


def test_float32_in_float32_out(rng):
    x, W, b, stride, padding = _make(rng, CONFIGS[1], np.float32)
    y, cache = conv3d_forward(x, W, b, stride, padding)
    g = conv3d_backward(np.ones_like(y), cache)
    assert y.dtype == g.dx.dtype == g.dW.dtype == g.db.dtype == np.float32
    y64, _ = conv3d_forward(x.astype(np.float64), W.astype(np.float64), b.astype(np.float64),
                            stride, padding)
    assert np.allclose(y, y64, rtol=1e-5, atol=1e-5)


def test_bad_inputs(rng):
    W = rng.standard_normal((2, 3, 3, 3, 3))
    with pytest.raises(ValueError, match=r"x: axis 1 \(C\) has size 4"):
        conv3d_forward(np.zeros((1, 4, 4, 4, 4)), W)
    with pytest.raises(ValueError, match=r"x: expected 5 dims"):
        conv3d_forward(np.zeros((1, 3, 4, 4)), W)
    bad = np.zeros((1, 3, 4, 4, 4))
    bad[0, 2, 1, 1, 1] = np.nan
    with pytest.raises(ValueError, match=r"x: non-finite value nan at index \(0, 2, 1, 1, 1\)"):
        conv3d_forward(bad, W)
    with pytest.raises(ValueError, match=r"spatial axis 2 has size 2"):
        conv3d_forward(np.zeros((1, 3, 4, 4, 2)), W)
    with pytest.raises(TypeError, match=r"stride: expected an int or 3 ints"):
        conv3d_forward(np.zeros((1, 3, 4, 4, 4)), W, stride=(1, 1))
    _, cache = conv3d_forward(np.zeros((1, 3, 4, 4, 4)), W)
    with pytest.raises(ValueError, match=r"dy: expected 5 dims"):
        conv3d_backward(np.zeros((1, 2, 2, 2)), cache)
