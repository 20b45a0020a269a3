"""rwref.bench.gemm_floor: the GEMMs of a step, in the orientation the ops run them."""

import numpy as np

from rwref.bench.gemm_floor import Gemm, step_gemms, time_gemms
from rwref.nn.conv2d import conv2d_forward
from rwref.nn.linear import linear_forward


def test_linear_and_conv_gemms_match_the_ops_shapes():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((2, 3, 5)).astype(np.float32)
    W = rng.standard_normal((7, 5)).astype(np.float32)
    _, lc = linear_forward(x, W)
    assert step_gemms(lc) == [Gemm("linear fwd", (6, 5), (5, 7), b_t=True),
                              Gemm("linear dx", (6, 7), (7, 5)),
                              Gemm("linear dW", (7, 6), (6, 5), a_t=True)]
    # stride 1: dx is the flipped-kernel correlation, (C, Co k k) @ (Co k k, B H W)
    xi = rng.standard_normal((2, 4, 6, 5)).astype(np.float32)
    Wc = rng.standard_normal((3, 4, 3, 3)).astype(np.float32)
    _, cc = conv2d_forward(xi, Wc, None, 1, 1)
    assert step_gemms(cc) == [Gemm("conv fwd", (3, 36), (36, 60)),
                              Gemm("conv dW", (36, 60), (60, 3), b_t=True),
                              Gemm("conv dx", (4, 27), (27, 60))]
    # stride 2: W_mat^T @ dy_mat then col2im; out 3 x 3 per image
    _, cs = conv2d_forward(xi, Wc, None, 2, 1)
    assert step_gemms(cs)[2] == Gemm("conv dx", (36, 3), (3, 18))
    # a cache reached twice counts once; flops of a GEMM are 2 M K N
    assert len(step_gemms((lc, [lc, {"again": lc}]))) == 3
    assert Gemm("g", (6, 5), (5, 7)).flops == 2 * 6 * 5 * 7


def test_time_gemms_sums_every_call():
    g = Gemm("linear fwd", (64, 32), (32, 16), b_t=True)
    h = Gemm("conv fwd", (8, 72), (72, 100))
    r = time_gemms([g, g, h], repeats=2)
    assert r["distinct"] == 2 and r["flops"] == 2 * g.flops + h.flops
    assert r["seconds"] > 0
    assert np.isclose(r["by_what"]["linear fwd"] + r["by_what"]["conv fwd"], r["seconds"])


def test_world_model_step_has_its_three_convolutions():
    from rwref.world.losses import teacher_forcing
    from rwref.world.model import WorldModel, WorldModelSpec
    rng = np.random.default_rng(0)
    cb = rng.standard_normal((2, 8, 4)).astype(np.float32)
    model = WorldModel(rng, cb, WorldModelSpec(dim=8, heads=2, blocks_per_scale=1,
                                               num_scales=2, max_frames=4))
    idx = rng.integers(0, 8, (1, 4, 2, 5, 5))
    disp = rng.standard_normal((1, 4, 2)).astype(np.float32)
    inp, _ = teacher_forcing(idx, disp, np.ones((1, 4), bool))
    _, cache = model.forward(inp["indices"], inp["prev_disp"])
    gemms = step_gemms(cache)
    whats = [g.what for g in gemms]
    # SpatialMix, Down, UpMerge: three convolutions, each with fwd, dW and dx
    assert whats.count("conv fwd") == 3 and whats.count("conv dx") == 3
    assert whats.count("linear fwd") == whats.count("linear dW") >= 8
