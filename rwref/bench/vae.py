"""Scene tokenizer (AM-VAE / VQ-VAE): training-iteration time, peak memory, conv throughput.

For each preset and variant, one training iteration = forward (Eq. 8-16 incl. the
Lovász term) + the hand-written backward + one AdamW step, on a batch of structured
occupancy grids (``rwref.amvae.toy``). Printed per row: iteration time, peak traced
memory, and the encoder+decoder throughput: the convolutions' FLOPs (counted from
the im2col shapes in the caches: 2 C_out (C kh kw) (B H' W') forward, twice that
backward) over the trunk's forward+backward time, as a fraction of the machine's
float32 matmul GFLOP/s measured in the same run (the yardstick).

``--quick`` (CI, < 40 s): the smoke preset and one tiny-preset VQ-VAE iteration.
The full run adds the tiny AM-VAE and the paper preset (200 x 200 x 16, batch 1). Paper
rows time a single iteration without warm-up and report no traced peak (a second,
traced iteration would double the run time): read ``rss_mb`` there, the process's peak
resident size so far (it only grows from row to row, and the paper rows come last).

``--trunk-options``: the tiny AM-VAE iteration with the 3D-convolution stem (``--encoder
3d``) and with two trunks (``--trunks separate``), each as a ratio to the default (2d,
shared) timed in the same run. ``--against REV``: the tiny VQ-VAE iteration of commit REV
beside this checkout (``against.py``).
"""

from __future__ import annotations

import time

import numpy as np

from .common import format_row, matmul_gflops, peak_rss_mb, peak_traced_mb


def add_arguments(parser) -> None:
    parser.add_argument("--quick", action="store_true", help="smoke + one tiny iteration (CI)")
    parser.add_argument("--repeats", type=int, default=1, help="timed iterations per row")
    parser.add_argument("--against", metavar="REV",
                        help="time the tiny VQ-VAE iteration of commit REV against this "
                             "checkout, alternating subprocesses, same run")
    parser.add_argument("--rounds", type=int, default=3, help="alternations for --against")
    parser.add_argument("--gemm-floor", action="store_true",
                        help="the tiny VQ-VAE iteration (B = 1) beside the time its GEMMs take alone")
    parser.add_argument("--trunk-options", action="store_true",
                        help="the tiny AM-VAE iteration with --encoder 3d and with --trunks "
                             "separate, each against the default 2d shared one, same run")


# The tiny VQ-VAE iteration (B=1) as a program both this checkout and an older commit run.
STEP_SNIPPET = """
import json
from rwref.bench.vae import bench_iteration
r = bench_iteration("tiny", "vqvae", 1, REPEATS)
print(json.dumps({"step_s": r["iter_s"]}))
"""


def conv_flops(cache) -> int:
    """Forward FLOPs of every convolution whose cache is somewhere inside ``cache``."""
    from ..nn.conv2d import Conv2dCache

    if isinstance(cache, Conv2dCache):
        rows, cols = cache.x_col.shape
        return 2 * int(cache.W.shape[0]) * int(rows) * int(cols)
    if isinstance(cache, (tuple, list)):
        return sum(conv_flops(c) for c in cache)
    return 0


def _batch(preset, batch: int) -> np.ndarray:
    from ..amvae.toy import toy_scene
    rng = np.random.default_rng(0)
    return np.stack([toy_scene(rng, preset.grid.shape) for _ in range(batch)])


def bench_iteration(preset_name: str, variant: str, batch: int, repeats: int = 1,
                    encoder: str = "2d", trunks: str = "shared") -> dict:
    """One training iteration's time and memory; the trunk throughput for 2d shared only
    (``trunk_s`` and ``trunk_gflops`` are None otherwise)."""
    import dataclasses

    from ..amvae.class_embedding import embed_fold_forward
    from ..amvae.model import SceneTokenizer
    from ..amvae.tokenizer_config import TokenizerConfig
    from ..config import get_preset
    from ..nn.optim import AdamW, decays_weight

    preset = get_preset(preset_name)
    cfg = dataclasses.replace(TokenizerConfig.from_preset(preset), encoder=encoder, trunks=trunks)
    model = SceneTokenizer(np.random.default_rng(0), cfg, variant)
    opt = AdamW(model.params, lr=1e-4, decay=decays_weight)
    occ = _batch(preset, batch)

    def iteration():
        _, cache = model.forward(occ)
        opt.step(model.backward(1.0, cache)[1])

    if preset_name != "paper":                         # paper: a single iteration (slow)
        iteration()                                    # warm-up (allocations, first touch)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        iteration()
        times.append(time.perf_counter() - t0)
    peak = peak_traced_mb(iteration) if preset_name != "paper" else None
    if (encoder, trunks) != ("2d", "shared"):
        return {"iter_s": min(times), "peak_mb": peak, "trunk_s": None, "trunk_gflops": None,
                "params": model.num_params()}

    # The trunk alone (encoder + decoder, forward + backward), for the throughput ratio.
    x = np.concatenate([embed_fold_forward(grid, model.params[f"{p.embedding}.table"])[0]
                        for p, grid in zip(model.passes, model.pass_grids(occ))])
    t0 = time.perf_counter()
    s, c_enc = model.enc.forward(x)
    f, c_dec = model.dec.forward(s, model.cfg.grid[:2])     # s has the decoder input's shape
    ds = model.dec.backward(np.ones_like(f), c_dec)[0]["ds"]
    model.enc.backward(ds, c_enc)
    trunk_s = time.perf_counter() - t0
    flops = 3 * (conv_flops(c_enc) + conv_flops(c_dec))   # forward + backward (2x forward)
    return {"iter_s": min(times), "peak_mb": peak, "trunk_s": trunk_s,
            "trunk_gflops": flops / trunk_s / 1e9, "params": model.num_params()}


def gemm_floor(repeats: int = 5) -> dict:
    """The tiny VQ-VAE iteration at B = 1 (the ``--against`` step) and its GEMMs alone."""
    from ..amvae.model import SceneTokenizer
    from ..amvae.tokenizer_config import TokenizerConfig
    from ..config import get_preset
    from .gemm_floor import step_gemms, time_gemms
    r = bench_iteration("tiny", "vqvae", 1, repeats)
    preset = get_preset("tiny")
    model = SceneTokenizer(np.random.default_rng(0), TokenizerConfig.from_preset(preset), "vqvae")
    _, cache = model.forward(_batch(preset, 1))
    floor = time_gemms(step_gemms(cache), repeats)
    return dict(floor, step_s=r["iter_s"])


def run(args) -> int:
    repeats = max(1, args.repeats)
    if args.gemm_floor:
        from .gemm_floor import print_gemm_floor
        print_gemm_floor("vae tiny vqvae B=1", gemm_floor(max(repeats, 3)))
        return 0
    if args.against:
        from .against import compare_against, print_comparison
        r = compare_against(args.against, STEP_SNIPPET.replace("REPEATS", str(repeats)),
                            rounds=max(1, args.rounds))
        print_comparison("vae tiny vqvae B=1 train iter", args.against, r, time_key="iter_s")
        return 0
    if args.trunk_options:
        base = bench_iteration("tiny", "amvae", 2, repeats)
        print(format_row("vae tiny amvae B=2 2d shared", iter_s=base["iter_s"],
                         peak_mb=base["peak_mb"], params=base["params"]))
        for encoder, trunks in (("3d", "shared"), ("2d", "separate")):
            r = bench_iteration("tiny", "amvae", 2, repeats, encoder, trunks)
            print(format_row(f"vae tiny amvae B=2 {encoder} {trunks}", iter_s=r["iter_s"],
                             peak_mb=r["peak_mb"], params=r["params"],
                             over_2d_shared=r["iter_s"] / base["iter_s"]))
        return 0
    yard = matmul_gflops(1024 if args.quick else 2048)
    print(format_row("matmul float32 (yardstick)", gflops=yard))
    if args.quick:
        rows = [("smoke", "vqvae", 2), ("smoke", "amvae", 2), ("tiny", "vqvae", 1)]
    else:
        rows = [("smoke", "amvae", 2), ("tiny", "vqvae", 2), ("tiny", "amvae", 2),
                ("paper", "vqvae", 1), ("paper", "amvae", 1)]
    for preset, variant, batch in rows:
        r = bench_iteration(preset, variant, batch, 1 if preset == "paper" else repeats)
        peak = "rss" if r["peak_mb"] is None else r["peak_mb"]
        print(format_row(f"vae {preset} {variant} B={batch} train iter", iter_s=r["iter_s"],
                         peak_mb=peak, rss_mb=peak_rss_mb(), trunk_fwd_bwd_s=r["trunk_s"],
                         trunk_gflops=r["trunk_gflops"], ratio_vs_matmul=r["trunk_gflops"] / yard,
                         params=r["params"]))
    print(format_row("process", peak_rss_mb=peak_rss_mb()))
    return 0
