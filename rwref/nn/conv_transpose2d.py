"""Transposed 2D convolution: the adjoint of conv2d (the learnable upsampler).

conv2d with kernel W (C_in, C_out, kh, kw) maps a (B, C_out, H_out, W_out)
image to a (B, C_in, H, W) one; call that linear map A. The transposed
convolution is A^T, i.e. *exactly* conv2d's input-gradient map:

    y = conv_transpose2d(x, W) + b = A^T x + b = col2im(W_mat^T @ x_mat) + b

    x_mat = x laid out as (C_in, B H W),   W_mat = W.reshape(C_in, C_out kh kw)

so that for every x, z:   <conv2d(z, W), x> = <z, conv_transpose2d(x, W)>.
Each input pixel "paints" a kh x kw patch of W, placed s pixels apart, onto the
output, and overlapping patches add up. (For stride 1 the shared code computes
the same map as a plain correlation with the flipped kernel and padding k-1-p.)
The weight layout (C_in, C_out, kh, kw) is PyTorch's ConvTranspose2d layout.

Backward (A^T is linear, so its adjoint is A again):

    dx = conv2d(dy, W)                         = W_mat @ im2col(dy)
    dW = x_mat @ im2col(dy)^T                  reshaped to (C_in, C_out, kh, kw)
    db = sum_{b, h, w} dy

Output size: H_out = (H - 1) sh - 2 ph + kh + oph (likewise W_out). Several
conv2d input sizes give the same conv2d output size when s > 1;
``output_padding`` (0 <= op < s) picks which one, as in PyTorch. Shapes:
x (B, C_in, H, W), W (C_in, C_out, kh, kw), b (C_out,) or None ->
y (B, C_out, H_out, W_out). Linear in x and W: no non-differentiable points.
Derivation: docs/derivations/conv.md.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from .conv2d import conv2d_input_grad
from .im2col import as_ntuple, channels_to_rows, im2col, rows_to_channels, weight_grad
from .module import Module, init_uniform_fan_in

__all__ = ["conv_transpose2d_forward", "conv_transpose2d_backward", "conv_transpose2d_output_size",
           "ConvTranspose2dCache", "ConvTranspose2dGrads", "ConvTranspose2d"]


class ConvTranspose2dCache(NamedTuple):
    x_mat: np.ndarray      # (C_in, B H W) the input in channel-major layout (for dW)
    W: np.ndarray          # (C_in, C_out, kh, kw) in the compute dtype
    x_shape: tuple         # (B, C_in, H, W)
    y_shape: tuple         # (B, C_out, H_out, W_out)
    stride: tuple
    padding: tuple
    has_bias: bool


class ConvTranspose2dGrads(NamedTuple):
    dx: np.ndarray
    dW: np.ndarray
    db: np.ndarray | None


def conv_transpose2d_output_size(spatial: tuple, kernel: tuple, stride: tuple, padding: tuple,
                                 output_padding: tuple) -> tuple:
    """H_out = (H - 1) s - 2 p + k + op per axis; raises if an output size is < 1."""
    out = tuple((S - 1) * s - 2 * p + k + op
                for S, k, s, p, op in zip(spatial, kernel, stride, padding, output_padding))
    if any(o < 1 for o in out):
        raise ValueError(f"conv_transpose2d: output size {out} is empty for input {spatial}, "
                         f"kernel {kernel}, stride {stride}, padding {padding}")
    return out


def conv_transpose2d_forward(x: np.ndarray, W: np.ndarray, b: np.ndarray | None = None,
                             stride=1, padding=0, output_padding=0):
    """y = conv2d_input_grad(x, W) + b. x (B, C_in, H, W), W (C_in, C_out, kh, kw).

    Returns (y (B, C_out, H_out, W_out), ConvTranspose2dCache).
    """
    dims = check_array("W", W, ("C_in", "C_out", "kh", "kw"))
    check_array("x", x, ("B", "C_in", "H", "W"), dims)
    if b is not None:
        check_array("b", b, ("C_out",), dims)
    kernel = tuple(W.shape[2:])
    stride = as_ntuple("stride", stride, 2, 1)
    padding = as_ntuple("padding", padding, 2, 0)
    output_padding = as_ntuple("output_padding", output_padding, 2, 0)
    if any(op >= s for op, s in zip(output_padding, stride)):
        raise ValueError(f"output_padding {output_padding} must be smaller than stride {stride} "
                         "on every axis (it only picks among the sizes one stride step apart)")
    out = conv_transpose2d_output_size(x.shape[2:], kernel, stride, padding, output_padding)
    y_shape = (x.shape[0], W.shape[1]) + out
    dtype = np.result_type(x, W) if b is None else np.result_type(x, W, b)
    x, W = x.astype(dtype, copy=False), W.astype(dtype, copy=False)
    # The forward IS conv2d's input-gradient map: that is what "transposed" means.
    y = conv2d_input_grad(x, W, y_shape, stride, padding)
    if b is not None:
        y += b.astype(dtype, copy=False)[:, None, None]
    cache = ConvTranspose2dCache(channels_to_rows(x), W, tuple(x.shape), y_shape, stride,
                                 padding, b is not None)
    return y, cache


def conv_transpose2d_backward(dy: np.ndarray, cache: ConvTranspose2dCache) -> ConvTranspose2dGrads:
    """dy (B, C_out, H_out, W_out) -> ConvTranspose2dGrads(dx like x, dW like W, db or None)."""
    x_mat, W, x_shape, y_shape, stride, padding, has_bias = cache
    check_array("dy", dy, y_shape, finite=False)
    dy = dy.astype(W.dtype, copy=False)
    C_in = W.shape[0]
    # im2col of dy gathers, for every input pixel, the output patch it painted.
    dy_col = im2col(dy, tuple(W.shape[2:]), stride, padding)         # (C_out kh kw, B H W)
    dx = rows_to_channels(np.ascontiguousarray(W.reshape(C_in, -1)) @ dy_col,
                          x_shape[0], x_shape[2:])                   # conv2d(dy, W)
    dW = weight_grad(x_mat, dy_col).reshape(W.shape)              # x_mat @ dy_col^T
    db = dy.sum(axis=(0, 2, 3)) if has_bias else None
    return ConvTranspose2dGrads(dx, dW, db)


class ConvTranspose2d(Module):
    """params: W (C_in, C_out, kh, kw), b (C_out,).

    Kaiming-uniform init. Each output pixel sums about C_in ceil(kh/sh) ceil(kw/sw)
    input terms (a pixel is covered by that many patches), so that is the fan-in
    that keeps the output variance near the input's.
    """

    def __init__(self, rng: np.random.Generator, c_in: int, c_out: int, kernel_size,
                 stride=1, padding=0, output_padding=0, bias: bool = True, dtype=np.float32):
        super().__init__()
        kh, kw = as_ntuple("kernel_size", kernel_size, 2, 1)
        self.stride = as_ntuple("stride", stride, 2, 1)
        self.padding = as_ntuple("padding", padding, 2, 0)
        self.output_padding = as_ntuple("output_padding", output_padding, 2, 0)
        fan_in = c_in * -(-kh // self.stride[0]) * -(-kw // self.stride[1])
        self.params["W"] = init_uniform_fan_in(rng, (c_in, c_out, kh, kw), fan_in, dtype)
        if bias:
            self.params["b"] = np.zeros(c_out, dtype)

    def forward(self, x):
        return conv_transpose2d_forward(x, self.params["W"], self.params.get("b"), self.stride,
                                        self.padding, self.output_padding)

    def backward(self, dy, cache):
        g = conv_transpose2d_backward(dy, cache)
        grads = {"W": g.dW}
        if "b" in self.params:
            grads["b"] = g.db
        return {"dx": g.dx}, grads
