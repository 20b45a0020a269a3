"""Reference cases for the convolution family of ``rwref.nn`` (DESIGN.md §8).

* ``conv2d``: B=2, C=3 -> C_out=4, a 7 x 6 input, 3 x 3 kernel, stride 2,
  padding 1 (odd and non-square sizes; output 4 x 3), float64.

``intermediate.01.x_col`` is the im2col matrix, shape (C kh kw, B H' W') = (27, 24):
rows ordered (c, i, j), columns ordered (b, h', w'), so that
``output.y`` = (param.W.reshape(4, 27) @ x_col + b) reshaped (C_out, B, H', W') and
moved to (B, C_out, H', W'). PyTorch users: ``F.unfold(x, 3, padding=1, stride=2)``
gives (B, 27, H' W'); ``x_col`` is that with the batch moved into the columns.
"""

from __future__ import annotations

import numpy as np

from ..nn.conv2d import conv2d_backward, conv2d_forward

from .registry import case_arrays, register


@register("conv2d", eqs=[], seed=201,
          description="conv2d B=2 C=3->4 on 7x6, 3x3 kernel, stride 2, padding 1, with bias")
def conv2d_case(rng: np.random.Generator) -> dict:
    B, C, C_out, H, W_ = 2, 3, 4, 7, 6
    x = rng.standard_normal((B, C, H, W_))
    W = rng.standard_normal((C_out, C, 3, 3)) / 3.0
    b = rng.standard_normal(C_out)
    y, cache = conv2d_forward(x, W, b, stride=2, padding=1)     # y (2, 4, 4, 3)
    dy = rng.standard_normal(y.shape)
    g = conv2d_backward(dy, cache)
    return case_arrays(
        inputs={"x": x}, params={"W": W, "b": b}, cotangents={"y": dy},
        intermediates=[("x_col", cache.x_col)],
        outputs={"y": y},
        grad_inputs={"x": g.dx}, grad_params={"W": g.dW, "b": g.db})
