"""im2col / col2im: turn a convolution into one matrix product.

A convolution with a (k_1 x ... x k_n) kernel looks at one small window of the
(zero-padded) input per output position. ``im2col`` copies every window into a
column of one big matrix, so that the whole convolution becomes a single GEMM
(see ``docs/derivations/conv.md``):

    x_col[(c, i_1..i_n), (b, o_1..o_n)] = xp[b, c, s_1 o_1 + i_1, ..., s_n o_n + i_n]

    rows    (c, i_1..i_n)  channel, then kernel offsets   -> C * prod(k) rows
    columns (b, o_1..o_n)  sample, then output positions -> B * prod(out) columns

where ``xp`` is x zero-padded by p_d on both sides of spatial axis d and the
output size is ``out_d = (S_d + 2 p_d - k_d) // s_d + 1``. The row order matches
``W.reshape(C_out, C * prod(k))`` for a PyTorch-layout kernel (C_out, C, k_1..k_n),
so ``y = W_mat @ x_col``. Channels come before the batch in the columns' major
axis so that the copy reads contiguous image rows (fast) and, for B = 1, the
GEMM result is already in (B, C_out, *out) order.

``col2im`` is the adjoint (transpose) of ``im2col``: it adds every column entry
back onto the input position it was copied from. Windows overlap when s < k,
so one input pixel receives the sum of all its copies:

    x[b, c, p] = sum over (i, o) with s o + i - pad = p of cols[(c, i), (b, o)]

It is written as prod(k) shifted strided slice-adds (9 for a 3x3 kernel), each
a vectorised NumPy add over all channels and positions, never a Python loop
over pixels. Padding positions are dropped at the end (they are constants, so
no gradient flows to them).

``conv_input_grad`` is the whole x-gradient of a convolution,
col2im(W_mat^T @ dy_mat), with a faster equivalent form for stride 1;
``weight_grad`` is the weight-gradient GEMM dy_mat @ x_col^T.

These functions are linear and piecewise-free: no non-differentiable points.
The n-d versions serve 2D (x (B, C, H, W)) and 3D (x (B, C, X, Y, Z)) alike;
``im2col_2d`` / ``im2col_3d`` and ``col2im_2d`` / ``col2im_3d`` are the checked
entry points with the dimensionality fixed.
"""

from __future__ import annotations

from math import prod

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from ..core.checks import check_array

__all__ = ["as_ntuple", "conv_output_size", "pad_input", "im2col", "col2im", "conv_input_grad",
           "weight_grad", "channels_to_rows", "rows_to_channels", "im2col_2d", "col2im_2d",
           "im2col_3d", "col2im_3d"]


def as_ntuple(name: str, value, n: int, minimum: int) -> tuple:
    """An int or a length-n sequence of ints -> a tuple of n ints, each >= minimum.

    Used for kernel_size, stride, padding and factors: ``2`` means ``(2, 2)`` in 2D.
    """
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        values = (int(value),) * n
    elif isinstance(value, (tuple, list)):
        if len(value) != n or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool)
                                      for v in value):
            raise TypeError(f"{name}: expected an int or {n} ints, got {value!r}")
        values = tuple(int(v) for v in value)
    else:
        raise TypeError(f"{name}: expected an int or {n} ints, got {value!r}")
    if any(v < minimum for v in values):
        raise ValueError(f"{name}: every entry must be >= {minimum}, got {value!r}")
    return values


def conv_output_size(name: str, spatial: tuple, kernel: tuple, stride: tuple,
                     padding: tuple) -> tuple:
    """out_d = (S_d + 2 p_d - k_d) // s_d + 1 per spatial axis; raises if a kernel
    does not fit into the padded input (the output would be empty)."""
    out = []
    for axis, (S, k, s, p) in enumerate(zip(spatial, kernel, stride, padding)):
        if S + 2 * p < k:
            raise ValueError(f"{name}: spatial axis {axis} has size {S} (+2*{p} padding = "
                             f"{S + 2 * p}), smaller than the kernel size {k}")
        out.append((S + 2 * p - k) // s + 1)
    return tuple(out)


def pad_input(x: np.ndarray, padding: tuple) -> np.ndarray:
    """Zero-pad the spatial axes (all axes after the first two) by p_d on each side.

    A preallocated zero buffer plus one slice assignment (faster than np.pad);
    returns x itself when there is no padding.
    """
    if not any(padding):
        return x
    B, C = x.shape[:2]
    xp = np.zeros((B, C) + tuple(S + 2 * p for S, p in zip(x.shape[2:], padding)), x.dtype)
    interior = tuple(slice(p, p + S) for p, S in zip(padding, x.shape[2:]))
    xp[(slice(None), slice(None)) + interior] = x
    return xp


def im2col(x: np.ndarray, kernel: tuple, stride: tuple, padding: tuple) -> np.ndarray:
    """Unchecked n-d im2col: x (B, C, *S) -> x_col (C * prod(k), B * prod(out)), contiguous.

    Callers (the conv ops) have already validated shapes and parsed kernel,
    stride and padding into tuples of n ints.
    """
    n = x.ndim - 2
    B, C = x.shape[:2]
    out = conv_output_size("x", x.shape[2:], kernel, stride, padding)
    xp = pad_input(x, padding)
    # A zero-copy view of every window: (B, C, *window starts, *k). Keeping only
    # every s-th window start gives exactly `out` starts per axis.
    win = sliding_window_view(xp, kernel, axis=tuple(range(2, 2 + n)))
    win = win[(slice(None), slice(None)) + tuple(slice(None, None, s) for s in stride)]
    # Reorder to (C, *k, B, *out) and copy once into a contiguous matrix.
    perm = (1,) + tuple(range(2 + n, 2 + 2 * n)) + (0,) + tuple(range(2, 2 + n))
    cols = np.ascontiguousarray(win.transpose(perm))
    return cols.reshape(C * prod(kernel), B * prod(out))


def col2im(cols: np.ndarray, x_shape: tuple, kernel: tuple, stride: tuple,
           padding: tuple) -> np.ndarray:
    """Unchecked n-d col2im (adjoint of :func:`im2col`): cols -> x (B, C, *S).

    Accumulates into a padded (C, B, *Sp) buffer so that both operands of every
    slice-add are laid out like ``cols`` (contiguous reads), then crops the
    padding and moves the batch axis back in front.
    """
    n = len(x_shape) - 2
    B, C = x_shape[:2]
    spatial = tuple(x_shape[2:])
    out = conv_output_size("x", spatial, kernel, stride, padding)
    cols = cols.reshape((C,) + tuple(kernel) + (B,) + out)
    acc = np.zeros((C, B) + tuple(S + 2 * p for S, p in zip(spatial, padding)), cols.dtype)
    for offset in np.ndindex(*kernel):
        # Column entries for kernel offset i went to padded positions s*o + i.
        target = tuple(slice(i, i + s * (m - 1) + 1, s) for i, s, m in zip(offset, stride, out))
        acc[(slice(None), slice(None)) + target] += cols[(slice(None),) + offset]
    crop = tuple(slice(p, p + S) for p, S in zip(padding, spatial))
    dx = acc[(slice(None), slice(None)) + crop]
    return np.ascontiguousarray(dx.transpose((1, 0) + tuple(range(2, 2 + n))))


def conv_input_grad(dy: np.ndarray, W: np.ndarray, x_shape: tuple, stride: tuple,
                    padding: tuple) -> np.ndarray:
    """dx for y = conv(x, W): the adjoint of x -> W_mat @ im2col(x), n-d, unchecked.

    dy (B, C_out, *out), W (C_out, C, *k) -> dx with shape x_shape (B, C, *S).
    Always equal to ``col2im(W_mat^T @ dy_mat)``; two ways to compute it:

    * general: one GEMM dx_col = W_mat^T @ dy_mat (C prod(k), B prod(out)), then
      col2im (prod(k) slice-adds).
    * stride 1 (and p <= k - 1 on every axis): correlating with W has as its
      adjoint the correlation of dy, zero-padded by k - 1 - p, with the kernel
      flipped in space and with its two channel axes swapped,
          dx[b, c, h] = sum_{o, i} dy_pad[b, o, h + i] W[o, c, k - 1 - i],
      i.e. one more im2col (of dy) and one GEMM whose output already is dx. It
      skips the scatter and, for C > C_out, writes a smaller column matrix
      (derivation: docs/derivations/conv.md section 2b).
    """
    kernel = tuple(W.shape[2:])
    C_out, C = W.shape[:2]
    n = len(kernel)
    if all(s == 1 for s in stride) and all(p <= k - 1 for p, k in zip(padding, kernel)):
        W_flip = np.flip(W, axis=tuple(range(2, 2 + n))).swapaxes(0, 1)   # (C, C_out, *k)
        W_flip = np.ascontiguousarray(W_flip).reshape(C, -1)
        dy_col = im2col(dy, kernel, stride, tuple(k - 1 - p for k, p in zip(kernel, padding)))
        return rows_to_channels(W_flip @ dy_col, x_shape[0], x_shape[2:])
    dx_col = np.ascontiguousarray(W.reshape(C_out, -1).T) @ channels_to_rows(dy)
    return col2im(dx_col, x_shape, kernel, stride, padding)


def weight_grad(dy_mat: np.ndarray, x_col: np.ndarray) -> np.ndarray:
    """dW_mat = dy_mat @ x_col^T: (C_out, N) x (K, N) -> (C_out, K), unchecked.

    Both operands are short and very wide (N = B * prod(out) is tens of
    thousands, C_out and K are tens to hundreds), so this GEMM sums over its
    long axis. It is computed as (x_col @ dy_mat^T)^T, the same products and
    sums, because OpenBLAS (multi-threaded) handles that orientation far
    better: measured on 2 cores with another process busy, dy_mat @ x_col.T
    took ~700 ms at C_out=32, K=576, N=40000, while x_col @ dy_mat.T took
    ~15-35 ms; single-threaded it is still ~1.15-1.6x faster. The product
    comes out transposed (column-major); one small copy (C_out * K entries)
    makes it C-contiguous again, like the parameter it is the gradient of.
    """
    return np.ascontiguousarray((x_col @ dy_mat.T).T)


def channels_to_rows(a: np.ndarray) -> np.ndarray:
    """(B, C, *S) -> (C, B * prod(S)) contiguous: the column layout of im2col's output.

    A free reshape when B = 1, one transposing copy otherwise.
    """
    B, C = a.shape[:2]
    return np.ascontiguousarray(np.moveaxis(a, 1, 0)).reshape(C, -1)


def rows_to_channels(m: np.ndarray, B: int, spatial: tuple) -> np.ndarray:
    """(C, B * prod(S)) -> (B, C, *S) contiguous: the inverse of :func:`channels_to_rows`."""
    C = m.shape[0]
    return np.ascontiguousarray(np.moveaxis(m.reshape((C, B) + tuple(spatial)), 0, 1))


# ----------------------------------------------------------------------------
# Checked entry points (the ones a reader or a test calls directly)
# ----------------------------------------------------------------------------

_SPATIAL = {2: ("H", "W"), 3: ("X", "Y", "Z")}


def _checked_im2col(n: int, x, kernel_size, stride, padding) -> np.ndarray:
    check_array("x", x, ("B", "C") + _SPATIAL[n])
    kernel = as_ntuple("kernel_size", kernel_size, n, 1)
    stride = as_ntuple("stride", stride, n, 1)
    padding = as_ntuple("padding", padding, n, 0)
    return im2col(x, kernel, stride, padding)


def _checked_col2im(n: int, cols, x_shape, kernel_size, stride, padding) -> np.ndarray:
    x_shape = tuple(int(v) for v in x_shape)
    if len(x_shape) != n + 2:
        raise ValueError(f"x_shape: expected {n + 2} dims (B, C, {', '.join(_SPATIAL[n])}), "
                         f"got {x_shape}")
    kernel = as_ntuple("kernel_size", kernel_size, n, 1)
    stride = as_ntuple("stride", stride, n, 1)
    padding = as_ntuple("padding", padding, n, 0)
    out = conv_output_size("x_shape", x_shape[2:], kernel, stride, padding)
    check_array("cols", cols, (x_shape[1] * prod(kernel), x_shape[0] * prod(out)))
    return col2im(cols, x_shape, kernel, stride, padding)


def im2col_2d(x: np.ndarray, kernel_size, stride=1, padding=0) -> np.ndarray:
    """x (B, C, H, W) -> x_col (C*kh*kw, B*H'*W'), rows (c, i, j), columns (b, h', w')."""
    return _checked_im2col(2, x, kernel_size, stride, padding)


def col2im_2d(cols: np.ndarray, x_shape: tuple, kernel_size, stride=1, padding=0) -> np.ndarray:
    """cols (C*kh*kw, B*H'*W') -> x (B, C, H, W): the adjoint of :func:`im2col_2d`."""
    return _checked_col2im(2, cols, x_shape, kernel_size, stride, padding)


def im2col_3d(x: np.ndarray, kernel_size, stride=1, padding=0) -> np.ndarray:
    """x (B, C, X, Y, Z) -> x_col (C*kx*ky*kz, B*X'*Y'*Z'), rows (c, i, j, l)."""
    return _checked_im2col(3, x, kernel_size, stride, padding)


def col2im_3d(cols: np.ndarray, x_shape: tuple, kernel_size, stride=1, padding=0) -> np.ndarray:
    """cols (C*kx*ky*kz, B*X'*Y'*Z') -> x (B, C, X, Y, Z): adjoint of :func:`im2col_3d`."""
    return _checked_col2im(3, cols, x_shape, kernel_size, stride, padding)
