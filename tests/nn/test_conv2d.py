import numpy as np
import pytest

from rwref.nn.conv2d import Conv2d, conv2d_backward, conv2d_forward
from rwref.nn.gradcheck import assert_gradcheck, assert_gradcheck_module


def _pair(v):
    return (v, v) if isinstance(v, int) else tuple(v)


def naive_conv2d(x, W, b, stride, padding):
    """Direct loops over every output entry (the definition, written independently)."""
    (sh, sw), (ph, pw) = _pair(stride), _pair(padding)
    B, C, H, Wd = x.shape
    C_out, _, kh, kw = W.shape
    xp = np.zeros((B, C, H + 2 * ph, Wd + 2 * pw))
    xp[:, :, ph:ph + H, pw:pw + Wd] = x
    Ho, Wo = (H + 2 * ph - kh) // sh + 1, (Wd + 2 * pw - kw) // sw + 1
    y = np.zeros((B, C_out, Ho, Wo))
    for n in range(B):
        for o in range(C_out):
            for h in range(Ho):
                for w in range(Wo):
                    patch = xp[n, :, sh * h:sh * h + kh, sw * w:sw * w + kw]
                    y[n, o, h, w] = np.sum(W[o] * patch) + (b[o] if b is not None else 0.0)
    return y


def naive_conv2d_backward(dy, x, W, stride, padding):
    """Scatter every output's cotangent back onto its window (loops)."""
    (sh, sw), (ph, pw) = _pair(stride), _pair(padding)
    B, C, H, Wd = x.shape
    C_out, _, kh, kw = W.shape
    xp = np.zeros((B, C, H + 2 * ph, Wd + 2 * pw))
    xp[:, :, ph:ph + H, pw:pw + Wd] = x
    dxp = np.zeros_like(xp)
    dW = np.zeros_like(W)
    for n in range(B):
        for o in range(C_out):
            for h in range(dy.shape[2]):
                for w in range(dy.shape[3]):
                    win = (n, slice(None), slice(sh * h, sh * h + kh), slice(sw * w, sw * w + kw))
                    dxp[win] += dy[n, o, h, w] * W[o]
                    dW[o] += dy[n, o, h, w] * xp[win]
    return dxp[:, :, ph:ph + H, pw:pw + Wd], dW, dy.sum(axis=(0, 2, 3))


# (B, C, C_out, H, W, kh, kw, stride, padding): odd sizes, stride 2, padding 0/1/2,
# non-square kernels and strides, batch > 1, C_out != C.
CONFIGS = [
    (1, 1, 1, 3, 3, 2, 2, 1, 0),
    (2, 3, 4, 7, 6, 3, 3, 2, 1),
    (2, 2, 3, 5, 5, 3, 2, (2, 1), (0, 2)),
    (1, 3, 2, 6, 7, 1, 3, 1, (1, 0)),
    (3, 2, 1, 4, 5, 2, 3, 2, 2),
    (2, 3, 2, 5, 6, 3, 3, 1, (2, 1)),
]
# Stride-1 configs with p <= k - 1 take the flipped-kernel dx path, the others
# (strided, or p > k - 1 like (1, 3) kernel with padding (1, 0)) the col2im path.


def _make(rng, cfg, dtype=np.float64):
    B, C, C_out, H, Wd, kh, kw, stride, padding = cfg
    x = rng.standard_normal((B, C, H, Wd)).astype(dtype)
    W = rng.standard_normal((C_out, C, kh, kw)).astype(dtype)
    b = rng.standard_normal(C_out).astype(dtype)
    return x, W, b, stride, padding


def test_hand_computed():
    # Cross-correlation, not convolution: a flipped-kernel implementation fails here.
    x = np.arange(1.0, 10.0).reshape(1, 1, 3, 3)
    W = np.array([[[[1.0, 2.0], [3.0, 4.0]]]])
    y, cache = conv2d_forward(x, W, np.array([0.5]))
    assert np.array_equal(y, [[[[37.5, 47.5], [67.5, 77.5]]]])
    g = conv2d_backward(np.ones((1, 1, 2, 2)), cache)
    assert np.array_equal(g.dW, [[[[12.0, 16.0], [24.0, 28.0]]]])   # window sums
    assert np.array_equal(g.dx, [[[[1.0, 3.0, 2.0], [4.0, 10.0, 6.0], [3.0, 7.0, 4.0]]]])
    assert np.array_equal(g.db, [4.0])


def test_hand_computed_stride_padding():
    # 3x3 all-ones kernel, stride 2, padding 1 on a 3x3 ones image: every window
    # covers a 2x2 corner of the image, so every output is 4.
    y, cache = conv2d_forward(np.ones((1, 1, 3, 3)), np.ones((1, 1, 3, 3)), stride=2, padding=1)
    assert np.array_equal(y, np.full((1, 1, 2, 2), 4.0))
    g = conv2d_backward(np.ones((1, 1, 2, 2)), cache)
    # the centre pixel is in all 4 windows, edges in 2, corners in 1
    assert np.array_equal(g.dx[0, 0], [[1.0, 2.0, 1.0], [2.0, 4.0, 2.0], [1.0, 2.0, 1.0]])


@pytest.mark.parametrize("cfg", CONFIGS)
def test_matches_naive_loops(rng, cfg):
    x, W, b, stride, padding = _make(rng, cfg)
    y, cache = conv2d_forward(x, W, b, stride, padding)
    assert np.allclose(y, naive_conv2d(x, W, b, stride, padding), rtol=1e-12, atol=1e-12)
    dy = rng.standard_normal(y.shape)
    g = conv2d_backward(dy, cache)
    dx, dW, db = naive_conv2d_backward(dy, x, W, stride, padding)
    assert np.allclose(g.dx, dx, rtol=1e-12, atol=1e-12)
    assert np.allclose(g.dW, dW, rtol=1e-12, atol=1e-12)
    assert np.allclose(g.db, db, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("cfg", CONFIGS)
def test_gradcheck(rng, cfg):
    x, W, b, stride, padding = _make(rng, cfg)
    assert_gradcheck(lambda x, W, b: conv2d_forward(x, W, b, stride, padding), conv2d_backward,
                     dict(x=x, W=W, b=b))


def test_gradcheck_without_bias(rng):
    x, W, _, stride, padding = _make(rng, CONFIGS[1])
    assert_gradcheck(lambda x, W: conv2d_forward(x, W, None, stride, padding), conv2d_backward,
                     dict(x=x, W=W))
    _, cache = conv2d_forward(x, W, None, stride, padding)
    assert conv2d_backward(np.ones((2, 4, 4, 3)), cache).db is None


def test_uncovered_rows_get_zero_gradient(rng):
    # H=6, k=3, s=2, p=0 -> windows start at rows 0, 2: row 5 is never read.
    x = rng.standard_normal((1, 2, 6, 6))
    y, cache = conv2d_forward(x, rng.standard_normal((3, 2, 3, 3)), stride=2)
    assert y.shape == (1, 3, 2, 2)
    g = conv2d_backward(rng.standard_normal(y.shape), cache)
    assert np.all(g.dx[:, :, 5, :] == 0) and np.all(g.dx[:, :, :, 5] == 0)
    assert np.all(g.dx[:, :, :5, :5] != 0)


def test_module_gradcheck(rng):
    conv = Conv2d(rng, 3, 2, (3, 2), stride=(2, 1), padding=1).astype(np.float64)
    conv.params["b"] = rng.standard_normal(2)    # non-zero bias exercises db
    assert_gradcheck_module(conv, dict(x=rng.standard_normal((2, 3, 5, 4))))
    assert set(conv.params) == {"W", "b"} and conv.params["W"].shape == (2, 3, 3, 2)


def test_module_without_bias(rng):
    conv = Conv2d(rng, 2, 3, 3, padding=1, bias=False).astype(np.float64)
    assert set(conv.params) == {"W"}
    assert_gradcheck_module(conv, dict(x=rng.standard_normal((1, 2, 4, 3))))


def test_float32_in_float32_out(rng):
    x, W, b, stride, padding = _make(rng, CONFIGS[1], np.float32)
    y, cache = conv2d_forward(x, W, b, stride, padding)
    assert y.dtype == np.float32
    dy = rng.standard_normal(y.shape).astype(np.float32)
    g = conv2d_backward(dy, cache)
    assert g.dx.dtype == g.dW.dtype == g.db.dtype == np.float32
    y64, c64 = conv2d_forward(x.astype(np.float64), W.astype(np.float64), b.astype(np.float64),
                              stride, padding)
    g64 = conv2d_backward(dy.astype(np.float64), c64)
    assert np.allclose(y, y64, rtol=1e-5, atol=1e-5)
    assert np.allclose(g.dx, g64.dx, rtol=1e-5, atol=1e-5)
    assert np.allclose(g.dW, g64.dW, rtol=1e-5, atol=1e-5)


def test_module_float32(rng):
    conv = Conv2d(rng, 4, 8, 3, padding=1)
    y, cache = conv.forward(rng.standard_normal((2, 4, 9, 7)).astype(np.float32))
    assert y.dtype == np.float32 and y.shape == (2, 8, 9, 7)
    dinputs, grads = conv.backward(np.ones_like(y), cache)
    assert dinputs["dx"].dtype == np.float32 and grads["W"].dtype == np.float32


def test_bad_inputs(rng):
    W = rng.standard_normal((4, 3, 3, 3))
    with pytest.raises(ValueError, match=r"x: axis 1 \(C\) has size 2"):
        conv2d_forward(np.zeros((1, 2, 5, 5)), W)
    with pytest.raises(ValueError, match=r"x: expected 4 dims"):
        conv2d_forward(np.zeros((3, 5, 5)), W)
    with pytest.raises(ValueError, match=r"W: expected 4 dims"):
        conv2d_forward(np.zeros((1, 3, 5, 5)), np.zeros((4, 3, 3)))
    bad = np.zeros((1, 3, 5, 5))
    bad[0, 1, 2, 3] = np.nan
    with pytest.raises(ValueError, match=r"x: non-finite value nan at index \(0, 1, 2, 3\)"):
        conv2d_forward(bad, W)
    with pytest.raises(ValueError, match=r"W: non-finite"):
        conv2d_forward(np.zeros((1, 3, 5, 5)), np.full((4, 3, 3, 3), np.inf))
    with pytest.raises(ValueError, match=r"b: axis 0 \(C_out\)"):
        conv2d_forward(np.zeros((1, 3, 5, 5)), W, np.zeros(3))
    with pytest.raises(ValueError, match=r"smaller than the kernel size 3"):
        conv2d_forward(np.zeros((1, 3, 2, 5)), W)
    with pytest.raises(ValueError, match=r"stride: every entry must be >= 1"):
        conv2d_forward(np.zeros((1, 3, 5, 5)), W, stride=0)
    with pytest.raises(TypeError, match=r"padding: expected an int or 2 ints"):
        conv2d_forward(np.zeros((1, 3, 5, 5)), W, padding=(1, 1, 1))
    with pytest.raises(TypeError, match=r"x: expected float32 or float64"):
        conv2d_forward(np.zeros((1, 3, 5, 5), dtype=np.int64), W)
    _, cache = conv2d_forward(np.zeros((1, 3, 5, 5)), W, padding=1)
    with pytest.raises(ValueError, match=r"dy: axis 1 has size 3, expected 4"):
        conv2d_backward(np.zeros((1, 3, 5, 5)), cache)
