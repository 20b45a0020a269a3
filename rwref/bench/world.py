"""World model (Eq. 17-20): one training iteration, its peak memory, the attention share.

Shapes: the ``tiny`` preset (latent 25 x 25, windows of T = 11 frames -> 10 input frames,
C = 64, 4 heads, 2 blocks per scale, 2 scales, G = 2 codebooks of K = 128 codes of D = 16,
2 windows per step) and paper-ish ones (latent 50 x 50, C = 128, 8 heads, 3 scales,
K = 512, D = 64, 1 window per step). One iteration = teacher-forced forward, Eq. 20 loss,
hand-written backward and an AdamW step. The same-run baseline is the same iteration with
the temporal attention's NumPy twin instead of the Numba kernel; the "attention share" is
the time spent inside the attention kernels (forward + backward) over the whole step.

``--profile``: a per-op table of one tiny step (cProfile's own time per function, so
``linear_forward`` and ``linear_backward`` are separate rows), as a share of the step.
``--against REV``: the tiny step of this checkout against the commit REV, timed in
alternating subprocesses (``against.py``); prints old / new.
"""

from __future__ import annotations

import time

import numpy as np

from .common import format_row, peak_traced_mb, print_profile, profile_step, time_call

SHAPES = {
    "tiny": dict(hw=25, dim=64, heads=4, blocks=2, scales=2, K=128, D=16, batch=2),
    "paperish": dict(hw=50, dim=128, heads=8, blocks=2, scales=3, K=512, D=64, batch=1),
}


def add_arguments(parser) -> None:
    parser.add_argument("--shapes", nargs="+", default=["tiny", "paperish"], choices=sorted(SHAPES))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="tiny shapes only, 1 repeat")
    parser.add_argument("--gemm-floor", action="store_true",
                        help="the tiny step beside the time its GEMMs take alone (gemm_floor.py)")
    parser.add_argument("--profile", action="store_true",
                        help="per-op table of one tiny step (forward and backward apart)")
    parser.add_argument("--against", metavar="REV",
                        help="also time the tiny step of commit REV, alternating, same run")
    parser.add_argument("--rounds", type=int, default=3, help="alternations for --against")


# The tiny step as a program both this checkout and an older commit can run.
STEP_SNIPPET = """
import json, time
from rwref.bench.world import _setup, SHAPES
try:
    from rwref.world.train import loss_and_grads
except ImportError:  # commits before the world stage took the other stages' shape (b0a43c0)
    from rwref.world.training import loss_and_grads
model, opt, batch = _setup(SHAPES["tiny"], "numba")
def step():
    _, grads, _ = loss_and_grads(model, batch, 1.0)
    opt.step(grads)
step(); step()
best = float("inf")
for _ in range(REPEATS):
    t0 = time.perf_counter(); step(); best = min(best, time.perf_counter() - t0)
print(json.dumps({"step_s": best}))
"""


class _AttentionTimer:
    """Wraps the temporal-attention kernels of ``rwref.world.temporal_mha`` to add up their time."""

    def __init__(self):
        self.seconds = 0.0

    PACKED = ("packed_attention_forward", "packed_attention_backward")

    def __enter__(self):
        from ..world import temporal_mha
        self.mod, self.saved = temporal_mha, dict(temporal_mha.KERNELS)
        for name, (fwd, bwd) in self.saved.items():
            temporal_mha.KERNELS[name] = (self._timed(fwd), self._timed(bwd))
        # the "numba" path calls the packed-layout kernels directly
        self.saved_packed = {name: getattr(temporal_mha, name) for name in self.PACKED}
        for name, fn in self.saved_packed.items():
            setattr(temporal_mha, name, self._timed(fn))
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
        for name, fn in self.saved_packed.items():
            setattr(self.mod, name, fn)


def _setup(shape: dict, kernel: str):
    from ..world.model import WorldModel, WorldModelSpec
    from ..world.train import make_optimizer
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
    from ..world.temporal_mha import KERNELS
    from ..world.train import loss_and_grads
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


def profile_rows(steps: int = 3, top: int = 18):
    """[(function, calls per step, seconds per step, share of the step)] for the tiny step."""
    from ..world.train import loss_and_grads
    model, opt, batch = _setup(SHAPES["tiny"], "numba")

    def step():
        _, grads, _ = loss_and_grads(model, batch, 1.0)
        opt.step(grads)
    return profile_step(step, steps, top)


def gemm_floor(repeats: int = 5) -> dict:
    """The tiny step (best of ``repeats``) and the GEMMs of one step timed alone."""
    from ..world.losses import teacher_forcing
    from ..world.train import loss_and_grads
    from .gemm_floor import step_gemms, time_gemms
    model, opt, batch = _setup(SHAPES["tiny"], "numba")

    def step():
        _, grads, _ = loss_and_grads(model, batch, 1.0)
        opt.step(grads)
    step_s = time_call(step, repeats=repeats, warmup=1).best_s
    inp, _ = teacher_forcing(batch["indices"], batch["prev_disp"], batch["valid"])
    _, cache = model.forward(inp["indices"], inp["prev_disp"])
    floor = time_gemms(step_gemms(cache), repeats)
    return dict(floor, step_s=step_s)


def run(args) -> int:
    if args.gemm_floor:
        from .gemm_floor import print_gemm_floor
        print_gemm_floor("world tiny", gemm_floor(max(1, args.repeats)))
        return 0
    if args.profile:
        print_profile("world step tiny profiled", *profile_rows())
        return 0
    if args.against:
        from .against import compare_against, print_comparison
        r = compare_against(args.against, STEP_SNIPPET.replace("REPEATS", str(max(1, args.repeats))),
                            rounds=max(1, args.rounds))
        print_comparison("world step tiny", args.against, r)
        return 0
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
