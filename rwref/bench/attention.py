"""Temporal attention (Eq. 18): the Numba kernel against its NumPy twin, same run.

World-model shapes: 2500 positions x 8 heads, T = 15 frames, d = 16, causal.
"""

from __future__ import annotations

import numpy as np

from .common import format_row, peak_traced_mb, set_numba_threads, time_call


def add_arguments(parser) -> None:
    parser.add_argument("--positions", type=int, default=2500)
    parser.add_argument("--heads", type=int, default=8)
    parser.add_argument("--frames", type=int, default=15)
    parser.add_argument("--dim", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=5,
                        help="best of this many runs, for both twins (the VM is noisy)")
    parser.add_argument("--quick", action="store_true", help="250 positions, 1 repeat")


def measure(positions, heads, frames, dim, repeats) -> dict:
    from ..world.fast.temporal_attention_numba import (temporal_attention_backward,
                                                           temporal_attention_forward)
    from ..world.temporal_attention import (temporal_attention_backward_numpy,
                                                temporal_attention_forward_numpy)
    rng = np.random.default_rng(0)
    shape = (positions, heads, frames, dim)
    q, k, v, dout = (rng.standard_normal(shape, dtype=np.float32) for _ in range(4))
    results = {}
    for name, fwd, bwd in [("numba", temporal_attention_forward, temporal_attention_backward),
                           ("numpy", temporal_attention_forward_numpy,
                            temporal_attention_backward_numpy)]:
        def both():
            _, cache = fwd(q, k, v)
            bwd(dout, cache)
        t = time_call(both, repeats=repeats)
        _, cache = fwd(q, k, v)
        tf = time_call(lambda: fwd(q, k, v), repeats=repeats)
        results[name] = {"total_s": t.best_s, "forward_s": tf.best_s, "peak_mb": peak_traced_mb(both)}
    return results


def run(args) -> int:
    positions = 250 if args.quick else args.positions
    repeats = 1 if args.quick else args.repeats
    r = measure(positions, args.heads, args.frames, args.dim, repeats)
    label = f"temporal attn {positions}x{args.heads}h T={args.frames} d={args.dim}"
    for name in ("numpy", "numba"):
        print(format_row(f"{label} [{name}]", fwd_s=r[name]["forward_s"], fwd_bwd_s=r[name]["total_s"],
                         peak_mb=r[name]["peak_mb"]))
    print(format_row(f"{label} ratio", numpy_over_numba=r["numpy"]["total_s"] / r["numba"]["total_s"]))
    old = set_numba_threads(1)
    try:
        one = measure(positions, args.heads, args.frames, args.dim, repeats)["numba"]["total_s"]
    finally:
        set_numba_threads(old)
    print(format_row(f"{label} threads", one_thread_s=one, all_threads_s=r["numba"]["total_s"],
                     scaling=one / r["numba"]["total_s"]))
    return 0
