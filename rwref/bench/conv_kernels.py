"""conv2d forward + backward timing (called by ``rwref bench nn``; not a CLI module).

FLOP count (multiply and add counted separately, as for a GEMM):

    forward   2 B C_out C k k H' W'      (the im2col GEMM)
    backward  2 x forward                (one GEMM for dW, one for dx)

so GFLOP/s here is directly comparable with the float32 matmul yardstick
``rwref.bench.common.matmul_gflops()``.
"""

from __future__ import annotations

import numpy as np

from ..nn.conv2d import conv2d_backward, conv2d_forward

from .common import peak_traced_mb, time_call

__all__ = ["bench_conv2d", "conv2d_flops"]


def conv2d_flops(batch: int, c_in: int, c_out: int, h_out: int, w_out: int, k: int) -> float:
    """Forward FLOPs of a k x k conv2d (the backward is twice this)."""
    return 2.0 * batch * c_out * c_in * k * k * h_out * w_out


def bench_conv2d(batch: int, c_in: int, c_out: int, h: int, w: int, k: int,
                 repeats: int = 3) -> dict:
    """Time float32 conv2d forward and backward at stride 1, 'same' padding k // 2.

    Returns a dict: forward_s, backward_s, total_s (best of ``repeats`` after one
    warm-up), forward_gflops, backward_gflops, gflops (total), peak_mb (peak
    traced NumPy memory of one forward + backward), flops (forward+backward).
    """
    rng = np.random.default_rng(0)
    pad = k // 2
    x = rng.standard_normal((batch, c_in, h, w), dtype=np.float32)
    W = (rng.standard_normal((c_out, c_in, k, k), dtype=np.float32)
         / np.float32(np.sqrt(c_in * k * k)))
    b = rng.standard_normal(c_out, dtype=np.float32)
    y, cache = conv2d_forward(x, W, b, 1, pad)
    dy = rng.standard_normal(y.shape, dtype=np.float32)
    h_out, w_out = y.shape[2:]
    del y

    t_fwd = time_call(lambda: conv2d_forward(x, W, b, 1, pad), repeats=repeats)
    t_bwd = time_call(lambda c=cache: conv2d_backward(dy, c), repeats=repeats)
    del cache

    def both():
        y, c = conv2d_forward(x, W, b, 1, pad)
        conv2d_backward(dy, c)

    t_tot = time_call(both, repeats=repeats)
    peak = peak_traced_mb(both)
    f_fwd = conv2d_flops(batch, c_in, c_out, h_out, w_out, k)
    return {
        "forward_s": t_fwd.best_s,
        "backward_s": t_bwd.best_s,
        "total_s": t_tot.best_s,
        "forward_gflops": f_fwd / t_fwd.best_s / 1e9,
        "backward_gflops": 2 * f_fwd / t_bwd.best_s / 1e9,
        "gflops": 3 * f_fwd / t_tot.best_s / 1e9,
        "flops": 3 * f_fwd,
        "peak_mb": peak,
    }
