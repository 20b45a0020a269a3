import numpy as np
import pytest

from rwref.nn.gradcheck import assert_gradcheck
from rwref.nn.im2col import (col2im_2d, col2im_3d, conv_input_grad, im2col_2d, im2col_3d,
                             weight_grad)


def naive_im2col(x, kernel, stride, padding):
    """Loop over (sample, output position) and copy the window into a column."""
    n = x.ndim - 2
    B, C = x.shape[:2]
    xp = np.pad(x, [(0, 0), (0, 0)] + [(p, p) for p in padding])
    out = tuple((S + 2 * p - k) // s + 1
                for S, k, s, p in zip(x.shape[2:], kernel, stride, padding))
    cols = np.zeros((C * int(np.prod(kernel)), B * int(np.prod(out))))
    col = 0
    for b in range(B):
        for o in np.ndindex(*out):
            window = xp[(b, slice(None)) + tuple(slice(s * i, s * i + k)
                                                 for s, i, k in zip(stride, o, kernel))]
            cols[:, col] = window.reshape(-1)      # row order (c, i_1, ..., i_n)
            col += 1
    assert n in (2, 3)
    return cols


CONFIGS_2D = [  # (x shape, kernel, stride, padding)
    ((1, 1, 3, 3), (2, 2), (1, 1), (0, 0)),
    ((2, 3, 5, 4), (3, 2), (2, 1), (1, 2)),
    ((2, 2, 7, 6), (3, 3), (2, 2), (1, 1)),
    ((1, 2, 4, 5), (1, 3), (1, 2), (2, 0)),
]
CONFIGS_3D = [
    ((1, 1, 3, 3, 3), (2, 2, 2), (1, 1, 1), (0, 0, 0)),
    ((2, 2, 4, 3, 5), (3, 2, 2), (2, 1, 2), (1, 0, 1)),
]


def test_hand_computed():
    x = np.arange(9.0).reshape(1, 1, 3, 3)
    cols = im2col_2d(x, 2)
    # each column is one 2x2 window, read row by row; columns run over (h', w')
    assert np.array_equal(cols, [[0, 1, 3, 4], [1, 2, 4, 5], [3, 4, 6, 7], [4, 5, 7, 8]])
    # col2im of ones counts how many windows cover each pixel
    assert np.array_equal(col2im_2d(np.ones((4, 4)), x.shape, 2)[0, 0],
                          [[1, 2, 1], [2, 4, 2], [1, 2, 1]])


@pytest.mark.parametrize("shape,kernel,stride,padding", CONFIGS_2D)
def test_2d_matches_naive_and_is_adjoint(rng, shape, kernel, stride, padding):
    x = rng.standard_normal(shape)
    cols = im2col_2d(x, kernel, stride, padding)
    assert np.array_equal(cols, naive_im2col(x, kernel, stride, padding))
    c = rng.standard_normal(cols.shape)
    back = col2im_2d(c, shape, kernel, stride, padding)
    assert np.isclose(np.sum(cols * c), np.sum(x * back), rtol=1e-12)
    assert_gradcheck(lambda x: (im2col_2d(x, kernel, stride, padding), None),
                     lambda dc, _: {"dx": col2im_2d(dc, shape, kernel, stride, padding)},
                     dict(x=x))


@pytest.mark.parametrize("shape,kernel,stride,padding", CONFIGS_3D)
def test_3d_matches_naive_and_is_adjoint(rng, shape, kernel, stride, padding):
    x = rng.standard_normal(shape)
    cols = im2col_3d(x, kernel, stride, padding)
    assert np.array_equal(cols, naive_im2col(x, kernel, stride, padding))
    c = rng.standard_normal(cols.shape)
    back = col2im_3d(c, shape, kernel, stride, padding)
    assert np.isclose(np.sum(cols * c), np.sum(x * back), rtol=1e-12)
    assert_gradcheck(lambda x: (im2col_3d(x, kernel, stride, padding), None),
                     lambda dc, _: {"dx": col2im_3d(dc, shape, kernel, stride, padding)},
                     dict(x=x))


def test_float32_and_contiguous(rng):
    x = rng.standard_normal((2, 3, 6, 5)).astype(np.float32)
    cols = im2col_2d(x, 3, 2, 1)
    assert cols.dtype == np.float32 and cols.flags.c_contiguous
    back = col2im_2d(cols, x.shape, 3, 2, 1)
    assert back.dtype == np.float32 and back.shape == x.shape and back.flags.c_contiguous


def test_bad_inputs():
    with pytest.raises(ValueError, match=r"x: expected 4 dims"):
        im2col_2d(np.zeros((1, 3, 3)), 2)
    with pytest.raises(ValueError, match=r"x: expected 5 dims"):
        im2col_3d(np.zeros((1, 1, 3, 3)), 2)
    with pytest.raises(ValueError, match=r"x: non-finite value nan"):
        im2col_2d(np.full((1, 1, 3, 3), np.nan), 2)
    with pytest.raises(ValueError, match=r"smaller than the kernel size 4"):
        im2col_2d(np.zeros((1, 1, 3, 3)), 4)
    with pytest.raises(TypeError, match=r"kernel_size: expected an int or 2 ints"):
        im2col_2d(np.zeros((1, 1, 3, 3)), True)
    with pytest.raises(ValueError, match=r"cols: axis 1 has size 5, expected 4"):
        col2im_2d(np.zeros((4, 5)), (1, 1, 3, 3), 2)
    with pytest.raises(ValueError, match=r"x_shape: expected 5 dims"):
        col2im_3d(np.zeros((8, 8)), (1, 1, 3, 3), 2)


@pytest.mark.parametrize("shape,kernel,padding", [
    ((2, 3, 5, 4), (3, 3), (1, 1)),
    ((1, 2, 6, 5), (3, 2), (2, 0)),        # p = k - 1: the largest padding of the fast form
    ((2, 1, 4, 5), (1, 3), (0, 2)),
    ((1, 2, 4, 3, 5), (3, 2, 3), (1, 1, 0)),
])
def test_stride1_input_grad_equals_col2im_form(rng, shape, kernel, padding):
    # conv_input_grad uses "flipped kernel on the (k-1-p)-padded dy" for stride 1;
    # it must equal the definition col2im(W_mat^T dy_mat). A version that forgets
    # the flip, or the channel swap, fails here (C != C_out, asymmetric kernels).
    n = len(kernel)
    B, C = shape[:2]
    C_out = 3
    stride = (1,) * n
    out = tuple(S + 2 * p - k + 1 for S, k, p in zip(shape[2:], kernel, padding))
    W = rng.standard_normal((C_out, C) + kernel)
    dy = rng.standard_normal((B, C_out) + out)
    dy_mat = np.moveaxis(dy, 1, 0).reshape(C_out, -1)
    col2im_nd = col2im_2d if n == 2 else col2im_3d
    expected = col2im_nd(W.reshape(C_out, -1).T @ dy_mat, shape, kernel, stride, padding)
    got = conv_input_grad(dy, W, shape, stride, padding)
    assert got.shape == shape
    assert np.allclose(got, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_weight_grad_is_dy_times_x_col_transposed(rng, dtype):
    # weight_grad computes dy_mat @ x_col^T as (x_col @ dy_mat^T)^T (faster in
    # OpenBLAS); same products and sums, so equal up to round-off, same dtype.
    dy_mat = rng.standard_normal((5, 300)).astype(dtype)
    x_col = rng.standard_normal((18, 300)).astype(dtype)
    got = weight_grad(dy_mat, x_col)
    assert got.shape == (5, 18) and got.dtype == dtype and got.flags.c_contiguous
    tol = 1e-12 if dtype == np.float64 else 1e-4
    assert np.allclose(got, dy_mat @ x_col.T, rtol=tol, atol=tol)
