"""conv2d and attention forward+backward at tokenizer / world-model shapes, and the
Lovász sort (packed keys against the stable argsort, same run).

Prints time, GFLOP/s, peak traced memory and the ratio against the machine's
float32 matmul GFLOP/s measured in the same run (the yardstick: a conv that
reaches 40% of it is as good as im2col + BLAS gets).
"""

from __future__ import annotations

from .common import format_row, matmul_gflops, peak_rss_mb

CONV_SHAPES = [  # (batch, c_in, c_out, h, w, k)
    (1, 64, 64, 100, 100, 3),
    (1, 128, 64, 200, 200, 3),
]
QUICK_CONV_SHAPES = [(1, 32, 32, 50, 50, 3)]


def add_arguments(parser) -> None:
    parser.add_argument("--quick", action="store_true", help="small shapes, one repeat (CI)")
    parser.add_argument("--repeats", type=int, default=3)


def run(args) -> int:
    from .attention_kernels import bench_attention
    from .conv_kernels import bench_conv2d

    repeats = 1 if args.quick else args.repeats
    yard = matmul_gflops(1024 if args.quick else 2048)
    print(format_row("matmul float32 (yardstick)", gflops=yard))
    for (b, ci, co, h, w, k) in (QUICK_CONV_SHAPES if args.quick else CONV_SHAPES):
        r = bench_conv2d(b, ci, co, h, w, k, repeats=repeats)
        print(format_row(f"conv2d {b}x{ci}->{co}x{h}x{w} k{k}", fwd_s=r["forward_s"],
                         bwd_s=r["backward_s"], total_s=r["total_s"], gflops=r["gflops"],
                         ratio_vs_matmul=r["gflops"] / yard, peak_mb=r["peak_mb"]))
    positions = 250 if args.quick else 2500
    r = bench_attention(positions=positions, heads=8, T=15, d=16, causal=True, repeats=repeats)
    print(format_row(f"attention {positions}x8 heads T=15 d=16 causal", fwd_s=r["forward_s"],
                     bwd_s=r["backward_s"], total_s=r["total_s"], gflops=r["gflops"],
                     ratio_vs_matmul=r["gflops"] / yard, peak_mb=r["peak_mb"]))
    from .lovasz_sort import print_rows as lovasz_rows
    lovasz_rows(args.quick, repeats)
    print(format_row("process", peak_rss_mb=peak_rss_mb()))
    return 0
