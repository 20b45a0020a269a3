"""Benchmark of the NumPy scaled dot-product attention (rwref.nn.attention).

The shape is the world model's temporal attention (Eq. 18): every spatial
position of the latent grid is one independent sequence, so ``positions`` is
the batch axis B of the (B, Hd, T, d) contract. Defaults: 50 x 50 latent
positions, 8 heads, T = 15 frames, d = 16, causal.

This module only provides :func:`bench_attention`; ``rwref bench nn`` calls it.

FLOP count (multiply-adds counted as 2): the forward does two batched matmuls
of B*Hd*T*T*d multiply-adds each (q k^T and P v), so 4 B Hd T^2 d; the
backward does four (dv, dP, dq, dk), so 8 B Hd T^2 d. Softmax and masking
are not counted.
"""

from __future__ import annotations

import numpy as np

from ..nn.attention import attention_backward, attention_forward

from .common import matmul_gflops, peak_traced_mb, time_call

__all__ = ["bench_attention"]


def bench_attention(positions: int = 2500, heads: int = 8, T: int = 15, d: int = 16,
                    causal: bool = True, repeats: int = 3) -> dict:
    """Time attention_forward + attention_backward in float32.

    Returns a dict with the shape, best wall times (forward_s, backward_s,
    total_s), GFLOP/s for each (``gflops`` = ``total_gflops``), the peak traced memory of one forward+backward
    (peak_mb), and the machine's float32 matmul rate measured in the same run
    (baseline_matmul_gflops) with the ratio total_gflops / baseline.
    """
    rng = np.random.default_rng(0)
    shape = (positions, heads, T, d)
    q = rng.standard_normal(shape, dtype=np.float32)
    k = rng.standard_normal(shape, dtype=np.float32)
    v = rng.standard_normal(shape, dtype=np.float32)
    dout = rng.standard_normal(shape, dtype=np.float32)

    _, cache = attention_forward(q, k, v, causal=causal)
    fwd = time_call(lambda: attention_forward(q, k, v, causal=causal), repeats=repeats)
    bwd = time_call(lambda c=cache: attention_backward(dout, c), repeats=repeats)

    def both():
        _, c = attention_forward(q, k, v, causal=causal)
        attention_backward(dout, c)

    del cache  # keep the peak measurement to what one call pair allocates
    peak = peak_traced_mb(both)

    flops_fwd = 4.0 * positions * heads * T * T * d
    flops_bwd = 2.0 * flops_fwd
    total_s = fwd.best_s + bwd.best_s
    baseline = matmul_gflops(n=1024, repeats=repeats)
    total_gflops = (flops_fwd + flops_bwd) / total_s / 1e9
    return {
        "shape": shape,
        "dtype": "float32",
        "causal": causal,
        "forward_s": fwd.best_s,
        "backward_s": bwd.best_s,
        "total_s": total_s,
        "forward_gflops": flops_fwd / fwd.best_s / 1e9,
        "backward_gflops": flops_bwd / bwd.best_s / 1e9,
        "total_gflops": total_gflops,
        "gflops": total_gflops,                # same as total_gflops (key shared with conv bench)
        "peak_mb": peak,
        "baseline_matmul_gflops": baseline,
        "ratio_vs_matmul": total_gflops / baseline,
    }
