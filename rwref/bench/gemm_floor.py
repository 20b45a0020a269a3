"""The GEMM floor of a training step: how long its matrix products alone take.

A step's linears and convolutions are BLAS GEMMs with glue around them (layout copies,
im2col, bias sums, norms, activations). To tell what faster glue can still win from what
only fewer FLOPs or a faster BLAS can, this module lists every GEMM one training step
runs, in the orientation our ops run it, and times each alone on random float32
operands of the same shapes (best of ``repeats``, after one warm-up call). The sum is
the step's floor at this machine's BLAS: no rewrite of the glue gets the step below it.

Where the GEMMs come from (the forward cache of one step, walked recursively):

    LinearCache (x (M, K), W (N, K)):   y = x W^T       (M, K) @ (K, N)^T-view
                                        dx = dy W       (M, N) @ (N, K)
                                        dW = dy^T x     (N, M)^T-view @ (M, K)
    Conv2dCache (x_col (Kc, P), W (Co, C, kh, kw)):
                                        y = W_mat x_col          (Co, Kc) @ (Kc, P)
                                        dW^T = x_col dy_mat^T    (Kc, P) @ (P, Co)^T-view
                                        dx, stride 1: W_flip dy_col   (C, Co kh kw) @ (Co kh kw, Px)
                                        dx, strided: W_mat^T dy_mat   (Kc, Co) @ (Co, P)

(``rwref/nn/linear.py``, ``rwref/nn/conv2d.py``, ``rwref/nn/im2col.py``.) The temporal
attention runs in a Numba kernel, not in BLAS, and is not a GEMM here.
"""

from __future__ import annotations

import time
from collections import Counter
from typing import NamedTuple

import numpy as np

from .common import format_row

__all__ = ["Gemm", "step_gemms", "time_gemms", "print_gemm_floor"]


class Gemm(NamedTuple):
    """A @ B with A of shape ``a`` (a transposed view of a C-contiguous (a[1], a[0]) array if
    ``a_t``) and B likewise; ``what`` names the op and pass."""
    what: str
    a: tuple
    b: tuple
    a_t: bool = False
    b_t: bool = False

    @property
    def flops(self) -> int:
        return 2 * self.a[0] * self.a[1] * self.b[1]


def _linear_gemms(c) -> list:
    x, W = c.x, c.W
    M, K, N = int(np.prod(x.shape[:-1])), x.shape[-1], W.shape[0]
    return [Gemm("linear fwd", (M, K), (K, N), b_t=True),
            Gemm("linear dx", (M, N), (N, K)),
            Gemm("linear dW", (N, M), (M, K), a_t=True)]


def _conv_gemms(c) -> list:
    Kc, P = c.x_col.shape
    Co, C, kh, kw = c.W.shape
    out = [Gemm("conv fwd", (Co, Kc), (Kc, P)),
           Gemm("conv dW", (Kc, P), (P, Co), b_t=True)]
    B, _, H, W = c.x_shape
    if all(s == 1 for s in c.stride) and all(p <= k - 1 for p, k in zip(c.padding, (kh, kw))):
        out.append(Gemm("conv dx", (C, Co * kh * kw), (Co * kh * kw, B * H * W)))
    else:
        out.append(Gemm("conv dx", (Kc, Co), (Co, P)))
    return out


def step_gemms(cache) -> list:
    """Every GEMM of the forward and backward whose cache is somewhere in ``cache``
    (tuples, NamedTuples, lists and dicts are walked; each cache object counts once)."""
    from ..nn.conv2d import Conv2dCache
    from ..nn.linear import LinearCache

    seen, found = set(), []

    def walk(obj):
        if id(obj) in seen or isinstance(obj, (np.ndarray, str, bytes, int, float)):
            return
        seen.add(id(obj))
        if isinstance(obj, LinearCache):
            found.extend(_linear_gemms(obj))
        elif isinstance(obj, Conv2dCache):
            found.extend(_conv_gemms(obj))
        elif isinstance(obj, dict):
            for v in obj.values():
                walk(v)
        elif isinstance(obj, (tuple, list)):
            for v in obj:
                walk(v)
    walk(cache)
    return found


def _operand(shape, transposed, rng):
    if transposed:
        return rng.standard_normal(shape[::-1]).astype(np.float32).T
    return rng.standard_normal(shape).astype(np.float32)


def time_gemms(gemms, repeats: int = 5) -> dict:
    """Time each distinct GEMM alone (best of ``repeats``) -> {"seconds": floor of the list,
    "flops": total, "by_what": {what: seconds}, "distinct": number of shapes timed}."""
    rng = np.random.default_rng(0)
    counts = Counter(gemms)
    best = {}
    for g in counts:
        a, b = _operand(g.a, g.a_t, rng), _operand(g.b, g.b_t, rng)
        a @ b
        t = float("inf")
        for _ in range(max(1, repeats)):
            t0 = time.perf_counter()
            a @ b
            t = min(t, time.perf_counter() - t0)
        best[g] = t
    by_what = Counter()
    for g, n in counts.items():
        by_what[g.what] += n * best[g]
    return {"seconds": sum(n * best[g] for g, n in counts.items()),
            "flops": sum(g.flops for g in gemms), "by_what": dict(by_what),
            "distinct": len(counts)}


def print_gemm_floor(label: str, r: dict) -> None:
    """The rows of ``rwref bench world|vae --gemm-floor`` for ``r``, a step time plus
    :func:`time_gemms`'s result."""
    print(format_row(f"{label} step", step_s=r["step_s"]))
    print(format_row(f"{label} GEMMs alone", gemm_s=r["seconds"], gflop=r["flops"] / 1e9,
                     gemm_gflops=r["flops"] / r["seconds"] / 1e9, shapes=r["distinct"]))
    for what, sec in sorted(r["by_what"].items(), key=lambda kv: -kv[1]):
        print(format_row(f"  {what}", gemm_s=sec))
    print(format_row(f"{label} ratio", gemm_share=r["seconds"] / r["step_s"],
                     step_over_floor=r["step_s"] / r["seconds"]))
