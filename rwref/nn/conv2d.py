"""2D convolution (cross-correlation, as in PyTorch) via im2col and one GEMM.

Forward, with xp the input zero-padded by (ph, pw):

    y[b, o, h, w] = b[o] + sum_{c, i, j} W[o, c, i, j] xp[b, c, sh h + i, sw w + j]

As matrices (``rwref.nn.im2col`` builds x_col, derivation in docs/derivations/conv.md):

    x_col = im2col(x)                      (C kh kw, B H' W')
    W_mat = W.reshape(C_out, C kh kw)      (C_out, C kh kw)
    y_mat = W_mat @ x_col                  (C_out, B H' W')   <- the one GEMM

Backward, with dy_mat = dy laid out like y_mat:

    db    = sum_{b, h, w} dy[b, o, h, w]
    dW    = dy_mat @ x_col^T                 reshaped to (C_out, C, kh, kw)
    dx    = col2im(W_mat^T @ dy_mat)         (B, C, H, W)

(for stride 1, dx is computed in the equivalent form "dy zero-padded by k-1-p,
correlated with the spatially flipped kernel", which needs no col2im scatter).

Shapes: x (B, C, H, W), W (C_out, C, kh, kw), b (C_out,) or None ->
y (B, C_out, H', W') with H' = (H + 2 ph - kh) // sh + 1 (likewise W').
stride and padding are an int or an (h, w) pair. The op is linear in x and in W
(bilinear overall), so it has no non-differentiable points. Computation runs in
the common dtype of x, W and b (float32 in, float32 out); the backward casts dy
to that dtype so grads match the parameters' dtype.

Input rows that no window touches (the last rows when (H + 2 ph - kh) is not a
multiple of sh) get a zero gradient, as they should: y does not depend on them.
``conv2d_input_grad`` (the x-gradient map on its own) is also the forward of the
transposed convolution (``rwref.nn.conv_transpose2d``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from .im2col import (as_ntuple, channels_to_rows, conv_input_grad, conv_output_size, im2col,
                     rows_to_channels, weight_grad)
from .module import Module, init_uniform_fan_in

__all__ = ["conv2d_forward", "conv2d_backward", "conv2d_input_grad", "Conv2dCache",
           "Conv2dGrads", "Conv2d"]


class Conv2dCache(NamedTuple):
    x_col: np.ndarray      # (C kh kw, B H' W') the im2col matrix (needed for dW)
    W: np.ndarray          # (C_out, C, kh, kw) in the compute dtype
    x_shape: tuple         # (B, C, H, W)
    stride: tuple          # (sh, sw)
    padding: tuple         # (ph, pw)
    has_bias: bool


class Conv2dGrads(NamedTuple):
    dx: np.ndarray
    dW: np.ndarray
    db: np.ndarray | None


def _parse(W: np.ndarray, stride, padding):
    return (tuple(W.shape[2:]), as_ntuple("stride", stride, 2, 1),
            as_ntuple("padding", padding, 2, 0))


def conv2d_forward(x: np.ndarray, W: np.ndarray, b: np.ndarray | None = None, stride=1,
                   padding=0):
    """y = conv2d(x, W) + b. x (B, C, H, W), W (C_out, C, kh, kw), b (C_out,) or None.

    Returns (y (B, C_out, H', W'), Conv2dCache).
    """
    dims = check_array("W", W, ("C_out", "C", "kh", "kw"))
    check_array("x", x, ("B", "C", "H", "W"), dims)
    if b is not None:
        check_array("b", b, ("C_out",), dims)
    kernel, stride, padding = _parse(W, stride, padding)
    B, C_out = x.shape[0], W.shape[0]
    out = conv_output_size("x", x.shape[2:], kernel, stride, padding)
    dtype = np.result_type(x, W) if b is None else np.result_type(x, W, b)
    W = W.astype(dtype, copy=False)
    x_col = im2col(x.astype(dtype, copy=False), kernel, stride, padding)
    # Both GEMM operands are C-contiguous float32/float64, so numpy hands this
    # straight to BLAS sgemm/dgemm.
    y_mat = np.ascontiguousarray(W.reshape(C_out, -1)) @ x_col      # (C_out, B H' W')
    y = rows_to_channels(y_mat, B, out)
    if b is not None:
        y += b.astype(dtype, copy=False)[:, None, None]
    return y, Conv2dCache(x_col, W, tuple(x.shape), stride, padding, b is not None)


def conv2d_input_grad(dy: np.ndarray, W: np.ndarray, x_shape: tuple, stride: tuple,
                      padding: tuple) -> np.ndarray:
    """dx = col2im(W_mat^T @ dy_mat): the adjoint of x -> conv2d(x, W) (unchecked).

    dy (B, C_out, H', W'), W (C_out, C, kh, kw) -> dx with shape x_shape (B, C, H, W).
    stride and padding are already (h, w) tuples. Also the forward of ConvTranspose2d.
    For stride 1 it is computed as the correlation of the padded dy with the
    flipped kernel (one im2col + one GEMM, no scatter); see
    ``rwref.nn.im2col.conv_input_grad``.
    """
    return conv_input_grad(dy, W, x_shape, stride, padding)


def conv2d_backward(dy: np.ndarray, cache: Conv2dCache,
                    need_dx: bool = True) -> Conv2dGrads:
    """dy (B, C_out, H', W') -> Conv2dGrads(dx (B, C, H, W), dW like W, db (C_out,) or None)."""
    x_col, W, x_shape, stride, padding, has_bias = cache
    out = conv_output_size("x", x_shape[2:], W.shape[2:], stride, padding)
    check_array("dy", dy, (x_shape[0], W.shape[0]) + out, finite=False)
    dy = dy.astype(W.dtype, copy=False)
    dy_mat = channels_to_rows(dy)                                     # (C_out, B H' W')
    # dy_mat @ x_col^T, in the orientation BLAS runs fastest (see weight_grad).
    dW = weight_grad(dy_mat, x_col).reshape(W.shape)
    # need_dx=False skips the input gradient (the input is data, e.g. images): dx None
    dx = conv2d_input_grad(dy, W, x_shape, stride, padding) if need_dx else None
    db = dy.sum(axis=(0, 2, 3)) if has_bias else None
    return Conv2dGrads(dx, dW, db)


class Conv2d(Module):
    """params: W (C_out, C, kh, kw), b (C_out,). Kaiming-uniform init with fan_in = C kh kw."""

    def __init__(self, rng: np.random.Generator, c_in: int, c_out: int, kernel_size,
                 stride=1, padding=0, bias: bool = True, dtype=np.float32):
        super().__init__()
        kh, kw = as_ntuple("kernel_size", kernel_size, 2, 1)
        self.stride = as_ntuple("stride", stride, 2, 1)
        self.padding = as_ntuple("padding", padding, 2, 0)
        self.params["W"] = init_uniform_fan_in(rng, (c_out, c_in, kh, kw), c_in * kh * kw, dtype)
        if bias:
            self.params["b"] = np.zeros(c_out, dtype)

    def forward(self, x):
        return conv2d_forward(x, self.params["W"], self.params.get("b"), self.stride,
                              self.padding)

    def backward(self, dy, cache, need_dx: bool = True):
        g = conv2d_backward(dy, cache, need_dx)
        grads = {"W": g.dW}
        if "b" in self.params:
            grads["b"] = g.db
        return {"dx": g.dx}, grads
