"""3D convolution (cross-correlation) over voxel volumes via im2col and one GEMM.

Exactly the 2D recipe of ``rwref.nn.conv2d`` with one more spatial axis (the
derivation is in docs/derivations/conv.md). With xp the zero-padded input:

    y[b, o, x, y, z] = b[o]
                     + sum_{c, i, j, l} W[o, c, i, j, l] xp[b, c, sx x + i, sy y + j, sz z + l]

    x_col = im2col(x)                         (C kx ky kz, B X' Y' Z')
    y_mat = W.reshape(C_out, -1) @ x_col      (C_out, B X' Y' Z')   <- the one GEMM

Backward, with dy_mat = dy laid out like y_mat:

    db = sum_{b, x, y, z} dy,   dW = dy_mat @ x_col^T,   dx = col2im(W_mat^T @ dy_mat)

Shapes: x (B, C, X, Y, Z), W (C_out, C, kx, ky, kz), b (C_out,) or None ->
y (B, C_out, X', Y', Z') with X' = (X + 2 px - kx) // sx + 1 (likewise Y', Z').
stride and padding are an int or an (x, y, z) triple. Linear in x and in W: no
non-differentiable points. Runs in the common dtype of x, W and b.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from .im2col import (as_ntuple, channels_to_rows, conv_input_grad, conv_output_size, im2col,
                     rows_to_channels, weight_grad)
from .module import Module, init_uniform_fan_in

__all__ = ["conv3d_forward", "conv3d_backward", "Conv3dCache", "Conv3dGrads", "Conv3d"]


class Conv3dCache(NamedTuple):
    x_col: np.ndarray      # (C kx ky kz, B X' Y' Z')
    W: np.ndarray          # (C_out, C, kx, ky, kz) in the compute dtype
    x_shape: tuple         # (B, C, X, Y, Z)
    stride: tuple          # (sx, sy, sz)
    padding: tuple         # (px, py, pz)
    has_bias: bool


class Conv3dGrads(NamedTuple):
    dx: np.ndarray
    dW: np.ndarray
    db: np.ndarray | None


def conv3d_forward(x: np.ndarray, W: np.ndarray, b: np.ndarray | None = None, stride=1,
                   padding=0):
    """y = conv3d(x, W) + b. x (B, C, X, Y, Z), W (C_out, C, kx, ky, kz), b (C_out,) or None.

    Returns (y (B, C_out, X', Y', Z'), Conv3dCache).
    """
    dims = check_array("W", W, ("C_out", "C", "kx", "ky", "kz"))
    check_array("x", x, ("B", "C", "X", "Y", "Z"), dims)
    if b is not None:
        check_array("b", b, ("C_out",), dims)
    kernel = tuple(W.shape[2:])
    stride = as_ntuple("stride", stride, 3, 1)
    padding = as_ntuple("padding", padding, 3, 0)
    B, C_out = x.shape[0], W.shape[0]
    out = conv_output_size("x", x.shape[2:], kernel, stride, padding)
    dtype = np.result_type(x, W) if b is None else np.result_type(x, W, b)
    W = W.astype(dtype, copy=False)
    x_col = im2col(x.astype(dtype, copy=False), kernel, stride, padding)
    y_mat = np.ascontiguousarray(W.reshape(C_out, -1)) @ x_col      # (C_out, B X'Y'Z')
    y = rows_to_channels(y_mat, B, out)
    if b is not None:
        y += b.astype(dtype, copy=False)[:, None, None, None]
    return y, Conv3dCache(x_col, W, tuple(x.shape), stride, padding, b is not None)


def conv3d_backward(dy: np.ndarray, cache: Conv3dCache,
                    need_dx: bool = True) -> Conv3dGrads:
    """dy (B, C_out, X', Y', Z') -> Conv3dGrads(dx like x, dW like W, db (C_out,) or None)."""
    x_col, W, x_shape, stride, padding, has_bias = cache
    kernel = tuple(W.shape[2:])
    out = conv_output_size("x", x_shape[2:], kernel, stride, padding)
    check_array("dy", dy, (x_shape[0], W.shape[0]) + out, finite=False)
    dy = dy.astype(W.dtype, copy=False)
    dy_mat = channels_to_rows(dy)                                     # (C_out, B X'Y'Z')
    dW = weight_grad(dy_mat, x_col).reshape(W.shape)              # dy_mat @ x_col^T
    # dx = col2im(W_mat^T @ dy_mat); for stride 1 in the flipped-kernel form
    # (see rwref.nn.im2col.conv_input_grad).
    dx = conv_input_grad(dy, W, x_shape, stride, padding) if need_dx else None  # None: skipped
    db = dy.sum(axis=(0, 2, 3, 4)) if has_bias else None
    return Conv3dGrads(dx, dW, db)


class Conv3d(Module):
    """params: W (C_out, C, kx, ky, kz), b (C_out,). Kaiming-uniform, fan_in = C kx ky kz."""

    def __init__(self, rng: np.random.Generator, c_in: int, c_out: int, kernel_size,
                 stride=1, padding=0, bias: bool = True, dtype=np.float32):
        super().__init__()
        kernel = as_ntuple("kernel_size", kernel_size, 3, 1)
        self.stride = as_ntuple("stride", stride, 3, 1)
        self.padding = as_ntuple("padding", padding, 3, 0)
        fan_in = c_in * kernel[0] * kernel[1] * kernel[2]
        self.params["W"] = init_uniform_fan_in(rng, (c_out, c_in) + kernel, fan_in, dtype)
        if bias:
            self.params["b"] = np.zeros(c_out, dtype)

    def forward(self, x):
        return conv3d_forward(x, self.params["W"], self.params.get("b"), self.stride,
                              self.padding)

    def backward(self, dy, cache, need_dx: bool = True):
        g = conv3d_backward(dy, cache, need_dx)
        grads = {"W": g.dW}
        if "b" in self.params:
            grads["b"] = g.db
        return {"dx": g.dx}, grads
