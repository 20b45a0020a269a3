"""World model (Eq. 17-20): one training iteration, its peak memory, the attention share.

Shapes: the ``tiny`` preset (latent 25 x 25, windows of T = 11 frames -> 10 input frames,
C = 64, 4 heads, 2 blocks per scale, 2 scales, G = 2 codebooks of K = 128 codes of D = 16,
2 windows per step) and paper-ish ones (latent 50 x 50, C = 128, 8 heads, 3 scales,
K = 512, D = 64, 1 window per step). One iteration = teacher-forced forward, Eq. 20 loss,
hand-written backward and an AdamW step. The same-run baseline is the same iteration with
the temporal attention's NumPy twin instead of the Numba kernel; the "attention share" is
the time spent inside the attention kernels (forward + backward) over the whole step.
"""

from __future__ import annotations

import time

import numpy as np

from .common import format_row, peak_traced_mb, time_call

SHAPES = {
    "tiny": dict(hw=25, dim=64, heads=4, blocks=2, scales=2, K=128, D=16, batch=2),
    "paperish": dict(hw=50, dim=128, heads=8, blocks=2, scales=3, K=512, D=64, batch=1),
}


def add_arguments(parser) -> None:
    parser.add_argument("--shapes", nargs="+", default=["tiny", "paperish"], choices=sorted(SHAPES))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="tiny shapes only, 1 repeat")


class _AttentionTimer:
    """Wraps the temporal-attention kernels of ``rwref.world.temporal_mha`` to add up their time."""

    def __init__(self):
        self.seconds = 0.0

    def __enter__(self):
        from rwref.world import temporal_mha
        self.mod, self.saved = temporal_mha, dict(temporal_mha.KERNELS)
        for name, (fwd, bwd) in self.saved.items():
            temporal_mha.KERNELS[name] = (self._timed(fwd), self._timed(bwd))
        return self

    def _timed(self, fn):
        def run(*a):
            t0 = time.perf_counter()
            try:
                return fn(*a)
            finally:
                self.seconds += time.perf_counter() - t0
        return run

    def __exit__(self, *exc):
        self.mod.KERNELS.clear()
        self.mod.KERNELS.update(self.saved)


def _setup(shape: dict, kernel: str):
    from rwref.world.model import WorldModel, WorldModelSpec
    from rwref.world.training import make_optimizer
    rng = np.random.default_rng(0)
    G = 2
    cb = rng.standard_normal((G, shape["K"], shape["D"])).astype(np.float32)
    spec = WorldModelSpec(dim=shape["dim"], heads=shape["heads"], blocks_per_scale=shape["blocks"],
                          num_scales=shape["scales"], max_frames=10, kernel=kernel)
    model = WorldModel(rng, cb, spec)
    B, hw = shape["batch"], shape["hw"]
    batch = {"indices": rng.integers(0, shape["K"], (B, 11, G, hw, hw)),
             "prev_disp": (rng.standard_normal((B, 11, 2)) + [2.5, 0]).astype(np.float32),
             "valid": np.ones((B, 11), bool)}
    return model, make_optimizer(model, 1e-3), batch


def measure(name: str, kernel: str, repeats: int) -> dict:
    """repeats = 1 (quick): one timed step, one traced step; else warm-up + best of repeats."""
    from rwref.world.temporal_mha import KERNELS
    from rwref.world.training import loss_and_grads
    model, opt, batch = _setup(SHAPES[name], kernel)
    # load the JIT-compiled kernel (float32) outside the timed step
    fwd, bwd = KERNELS[kernel]
    q = np.ones((2, 1, 3, 4), np.float32)
    bwd(q, fwd(q, q, q)[1])

    def step():
        _, grads, _ = loss_and_grads(model, batch, 1.0)
        opt.step(grads)
    with _AttentionTimer() as timer:
        t0 = time.perf_counter()
        step()
        total = time.perf_counter() - t0
    best = total if repeats <= 1 else min(total, time_call(step, repeats=repeats, warmup=0).best_s)
    return {"step_s": best, "attn_share": timer.seconds / total, "attn_s": timer.seconds,
            "peak_mb": peak_traced_mb(step), "params": model.num_params()}


def run(args) -> int:
    shapes = ["tiny"] if args.quick else args.shapes
    repeats = 1 if args.quick else args.repeats
    for name in shapes:
        s = SHAPES[name]
        label = f"world step {name} {s['hw']}x{s['hw']} T=10 C={s['dim']} B={s['batch']}"
        numba_r = measure(name, "numba", repeats)
        print(format_row(f"{label} [numba]", step_s=numba_r["step_s"], peak_mb=numba_r["peak_mb"],
                         attn_s=numba_r["attn_s"], attn_share=numba_r["attn_share"],
                         params=numba_r["params"]))
        numpy_r = measure(name, "numpy", repeats)
        print(format_row(f"{label} [numpy twin]", step_s=numpy_r["step_s"],
                         peak_mb=numpy_r["peak_mb"], attn_s=numpy_r["attn_s"],
                         attn_share=numpy_r["attn_share"]))
        print(format_row(f"{label} ratio", numpy_twin_over_numba=numpy_r["step_s"] / numba_r["step_s"]))
    return 0
