import numpy as np

from rwref.bench.vae import conv_flops
from rwref.nn.conv2d import conv2d_forward


def test_conv_flops_counts_every_conv_in_nested_caches(rng):
    x = rng.standard_normal((2, 3, 6, 5)).astype(np.float32)
    W = rng.standard_normal((4, 3, 3, 3)).astype(np.float32)
    _, c1 = conv2d_forward(x, W, padding=1)                  # out 6 x 5
    _, c2 = conv2d_forward(x, W, stride=2, padding=1)        # out 3 x 3
    per = lambda hw: 2 * 4 * (3 * 9) * (2 * hw)
    assert conv_flops(c1) == per(30)
    assert conv_flops([c1, (None, c2)]) == per(30) + per(9)


def test_bench_iteration_builds_the_requested_encoder_and_trunks():
    from rwref.bench.vae import bench_iteration
    base = bench_iteration("smoke", "amvae", 1)
    both = bench_iteration("smoke", "amvae", 1, 1, "3d", "separate")
    # separate trunks double the trunk parameters; the stems add a few more
    assert both["params"] > 1.9 * base["params"]
    assert base["trunk_gflops"] > 0 and both["trunk_gflops"] is None
    assert both["iter_s"] > 0
