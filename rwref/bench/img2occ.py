"""``rwref bench img2occ``: Img2Occ training-iteration cost and the Table 5 claim made concrete.

Part 1, the training iteration (forward + backward of the whole model and the
training loss of ``TrainOptions()``, all six cameras) at the ``tiny`` and ``paper`` presets, on random
images and random sparse labels, with the model at initialisation: every
frustum Gaussian is alive (opacity ~0.12), the worst case for the rasterizer
(training prunes free voxels as their opacity falls below 1/255). ``paper``
runs one iteration (``--paper forward`` measures the forward only).

Part 2, Table 5: the paper claims Gaussian splatting needs far less memory than
NeRF-style ray marching over the same voxels. Both renderers get the same
volume (an Occ3D-like scene at the preset grid: a ground layer plus random
boxes, ~5-10 % occupied; opacity 0.95 occupied and ~3e-4 free), the same six
cameras, the same image size and the same cotangents, and each runs forward +
backward to the voxel values:

* Gaussians: one per voxel anchor in the camera's frustum with o >= 1/255,
  ``rwref.splat.render`` + ``render_backward`` (the Img2Occ renderer);
* ray marching: ``rwref.img2occ.studies.raymarch`` with ``--samples`` samples per ray
  (default 96), trilinear lookups, the volume-rendering weights.

Every measurement runs in a fresh forked process, so its peak RSS growth is its
own; the traced peak (tracemalloc: NumPy buffers) is printed too. The ratio
line divides ray marching by splatting. At ``paper`` the ray marcher would need
~20 GB, so it runs on a band of image rows and its numbers are scaled to the
full images (linear in the number of rays; the line says "extrapolated").

``--profile``: cProfile's own time per function over the tiny training step of
``tiny_step`` (forward, a pinned objective: Eq. 7 + L_dn + L_term + L_s2d at their weights
of 393f970, no class weights; backward and AdamW), as a share of the step.
``--against REV``: the same step of this checkout against the commit REV, timed in
alternating subprocesses (``against.py``) on the same random batch, so the ratio is the
code's, not the objective's. Both time the six current cameras only; the multi-frame step
the default trains is profiled by docs/results/img2occ_profile/profile_multiframe.py.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import resource
import time
import tracemalloc

import numpy as np

from .common import format_row, matmul_gflops, peak_rss_mb, print_profile, profile_step

__all__ = ["add_arguments", "run", "volume_scene", "random_batch", "splat_volume", "raymarch_volume",
           "measure", "tiny_step", "against_snippet"]


def add_arguments(parser) -> None:
    parser.add_argument("--quick", action="store_true",
                        help="tiny preset only, one repeat, 64 ray samples (< 40 s)")
    parser.add_argument("--presets", default="tiny,paper", help="comma-separated presets")
    parser.add_argument("--paper", choices=("iteration", "forward"), default="iteration",
                        help="what to time at the paper preset")
    parser.add_argument("--samples", type=int, default=96, help="ray-marching samples per ray")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--profile", action="store_true",
                        help="per-function table of the tiny training step (cProfile own time)")
    parser.add_argument("--against", metavar="REV",
                        help="time the tiny training step of commit REV beside this checkout's")
    parser.add_argument("--rounds", type=int, default=3, help="alternations for --against")
    parser.add_argument("--repeats", type=int, default=3, help="timed steps per --against run")


def tiny_step(seed: int = 0):
    """One tiny Img2Occ training step on a random batch: forward, a pinned objective
    (Eq. 7 + L_dn + L_term + L_s2d at the default weights of 393f970, no class weights,
    so the step does not change with TrainOptions' defaults), backward, AdamW.
    Returns the step as a callable. ``--against`` runs this function's source in both
    trees, so it imports by absolute names that an older tree has too."""
    import numpy as np
    from rwref.bench.img2occ import random_batch
    from rwref.config import get_preset
    from rwref.img2occ.model import Img2Occ
    from rwref.img2occ.train import TrainOptions, objective_from_options
    from rwref.nn.optim import AdamW
    spec, inputs, targets = random_batch(get_preset("tiny"), np.random.default_rng(seed))
    model = Img2Occ(np.random.default_rng(seed), spec)
    opts = TrainOptions(depth_net_weight=1.0, termination_weight=3.0, sem2d_weight=1.0)
    objective = objective_from_options(model, opts)
    optimizer = AdamW(model.params, lr=1e-4)

    def step():
        _, _, _, cache = objective.run(inputs, targets)
        _, grads = objective.backward(1.0, cache)
        optimizer.step(grads)
    return step


# The timing program of --against: the source of tiny_step (above) and a best-of loop.
STEP_SNIPPET = """
import json, time
TINY_STEP
step = tiny_step()
step(); step()
best = float("inf")
for _ in range(REPEATS):
    t0 = time.perf_counter(); step(); best = min(best, time.perf_counter() - t0)
print(json.dumps({"step_s": best}))
"""


def against_snippet(repeats: int) -> str:
    """STEP_SNIPPET with tiny_step's source pasted in: the same step code in both trees."""
    import inspect
    return (STEP_SNIPPET.replace("TINY_STEP", inspect.getsource(tiny_step))
            .replace("REPEATS", str(max(1, repeats))))


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def _child(conn, fn):
    try:
        # Warm the rasterizer kernels up here, in the child: a parent that had run
        # them would have started Numba's OpenMP threads, and GNU OpenMP aborts a
        # child forked after that ("fork() called from a process already using GNU
        # OpenMP"). The JIT / cache load stays outside the timing and the baselines.
        _warm_up_numba()
        base = _rss_mb()
        tracemalloc.start()
        t0 = time.perf_counter()
        out = fn()
        dt = time.perf_counter() - t0
        _, traced = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        conn.send((dt, traced / 1e6, peak - base, out))
    except BaseException as exc:          # report it to the parent instead of hanging it
        conn.send(exc)
    finally:
        conn.close()


def _check_forkable() -> None:
    """Refuse to fork once this process has started Numba's GNU OpenMP threads: the child
    would abort in its first parallel kernel (see ``_child``) with no useful message."""
    import numba
    try:
        layer = numba.threading_layer()
    except ValueError:                     # no parallel kernel has run yet: safe to fork
        return
    if layer == "omp":
        raise RuntimeError("measure() forks, and this process has already run Numba parallel "
                           "kernels on the GNU OpenMP threading layer, which a forked child "
                           "cannot use; measure in a fresh process (as `rwref bench img2occ` "
                           "does)")


def measure(fn):
    """(seconds, traced peak MB, peak RSS growth MB, fn's return) of ``fn()`` in a forked child.

    tracemalloc slows NumPy allocation a little; the time includes that. A child
    that fails raises here (with its exception, or its exit code if it died).
    """
    _check_forkable()
    ctx = mp.get_context("fork")
    a, b = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_child, args=(b, fn))
    p.start()
    b.close()              # no write end left in the parent: a dead child gives EOF, not a hang
    try:
        res = a.recv()
    except EOFError:
        p.join()
        raise RuntimeError(f"the measurement process died (exit code {p.exitcode}) before "
                           f"reporting") from None
    p.join()
    if isinstance(res, BaseException):
        raise RuntimeError(f"the measurement process failed: {res!r}") from res
    return res


def _rig(preset):
    from .splat import ring_rig
    H, W = preset.images.hw
    vm, K = ring_rig(W, H)
    c2e = np.linalg.inv(vm)
    return K, c2e


def random_batch(preset, rng, label_fraction: float = 0.1):
    """Random images and sparse labels (depths inside the grid) for a model of ``preset``."""
    from ..img2occ.inputs import prepare_inputs, prepare_targets
    from ..img2occ.model import ModelSpec
    spec = ModelSpec.from_preset(preset)
    K, c2e = _rig(preset)
    V, (H, W) = preset.num_cameras, preset.images.hw
    images = rng.integers(0, 256, (V, H, W, 3), dtype=np.uint8)
    lab = rng.random((V, H, W)) < label_fraction
    sem = np.where(lab, rng.integers(0, 17, (V, H, W)), 255).astype(np.uint8)
    depth = np.where(lab, rng.uniform(2.0, 30.0, (V, H, W)), 0).astype(np.float32)
    return spec, prepare_inputs(spec, images, K, c2e), prepare_targets(spec, sem, depth, K, c2e)


def volume_scene(grid, rng, n_boxes: int = 40):
    """Density logits (X, Y, Z) and semantic logits (17, X, Y, Z) of an Occ3D-like scene."""
    X, Y, Z = grid.shape
    f = 0.4 / grid.voxel_size
    occ = np.full((X, Y, Z), -1)
    ground = max(int(round((0.0 - grid.range_min[2]) / grid.voxel_size - 0.5)), 0)
    occ[:, :, ground] = 11
    for _ in range(n_boxes):
        c = rng.integers(0, X, 2)
        if np.abs(c - X // 2).max() < 8 * f:
            continue
        half = np.maximum((rng.integers(2, 9, 2) * f).astype(int), 1)
        top = min(max(int(rng.integers(4, 12) * f), ground + 2), Z)
        occ[max(c[0] - half[0], 0):c[0] + half[0], max(c[1] - half[1], 0):c[1] + half[1],
            ground + 1:top] = rng.integers(0, 11)
    density = np.where(occ >= 0, 3.0, -8.0).astype(np.float32)
    sem = np.zeros((17, X, Y, Z), np.float32)
    idx = np.argwhere(occ >= 0)
    sem[(occ[tuple(idx.T)],) + tuple(idx.T)] = 5.0
    return density, sem, float((occ >= 0).mean())


def _iteration(preset_name, seed, forward_only=False):
    from ..config import get_preset
    from ..img2occ.model import Img2Occ
    from ..img2occ.train import TrainOptions, objective_from_options
    preset = get_preset(preset_name)
    spec, inputs, targets = random_batch(preset, np.random.default_rng(seed))
    model = Img2Occ(np.random.default_rng(seed), spec)
    obj = objective_from_options(model, TrainOptions())      # rwref's training objective
    t0 = time.perf_counter()
    values, _, maps, cache = obj.run(inputs, targets)
    t1 = time.perf_counter()
    if not forward_only:
        obj.backward(1.0, cache)
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1, int(maps.num_gaussians.sum()), model.num_params()


def splat_volume(preset_name: str, seed: int) -> int:
    """Splat the Occ-like volume into the six ring cameras, forward + backward; returns N."""
    from ..config import get_preset
    from ..img2occ.anchors import FREE_CHANNEL, NUM_CHANNELS
    from ..img2occ.inputs import build_geometry
    from ..img2occ.model import ModelSpec
    from ..nn.activations import stable_sigmoid
    from ..nn.softmax import stable_softmax
    from ..splat.render import render, render_backward
    preset = get_preset(preset_name)
    spec = ModelSpec.from_preset(preset)
    K, c2e = _rig(preset)
    geom = build_geometry(spec, K, c2e)
    density, sem, _ = volume_scene(spec.grid, np.random.default_rng(seed))
    o_all = stable_sigmoid(density.reshape(-1))
    p_all = stable_softmax(sem.reshape(17, -1).T, axis=1)
    bg = np.zeros(NUM_CHANNELS, np.float32)
    bg[FREE_CHANNEL] = 1
    H, W = spec.image_hw
    n = 0
    rng = np.random.default_rng(1)
    for v in range(K.shape[0]):
        idx = np.nonzero(geom.frustum[v] & (o_all >= 1 / 255))[0]
        n += idx.size
        cols = np.concatenate([p_all[idx], np.zeros((idx.size, 1), np.float32)], axis=1)
        scales = np.full((idx.size, 3), 0.5 * spec.voxel_size, np.float32)
        quats = np.tile(np.array([1, 0, 0, 0], np.float32), (idx.size, 1))
        out, cache = render(geom.centres[idx].astype(np.float32), quats, scales, o_all[idx], cols,
                            geom.viewmats[v:v + 1], K[v:v + 1], W, H, bg)
        render_backward(rng.standard_normal(out.semantic.shape).astype(np.float32),
                        rng.standard_normal(out.depth.shape).astype(np.float32),
                        np.zeros_like(out.alpha), cache)
    return n


def raymarch_volume(preset_name: str, seed: int, samples: int, row_fraction: float = 1.0) -> int:
    """Ray-march the same volume into the same cameras, forward + backward; returns the rows."""
    from ..config import get_preset
    from ..img2occ.model import ModelSpec
    from ..img2occ.geometry import viewmats_from_cam_to_ego
    from ..img2occ.studies.raymarch import density_from_logit, raymarch_backward, raymarch_forward
    preset = get_preset(preset_name)
    spec = ModelSpec.from_preset(preset)
    K, c2e = _rig(preset)
    vm = viewmats_from_cam_to_ego(c2e)
    density, sem, _ = volume_scene(spec.grid, np.random.default_rng(seed))
    sigma = density_from_logit(density, spec.voxel_size).astype(np.float32)
    e = np.exp(sem - sem.max(0, keepdims=True))
    probs = np.concatenate([e / e.sum(0, keepdims=True), np.zeros((1,) + sem.shape[1:], np.float32)])
    bg = np.zeros(18, np.float32)
    bg[17] = 1
    H, W = spec.image_hw
    h = max(1, int(round(H * row_fraction)))
    rng = np.random.default_rng(1)
    for v in range(K.shape[0]):
        Kb = K[v].copy()
        Kb[1, 2] -= (H - h) / 2.0                  # the central band of h rows
        (S, D), cache = raymarch_forward(sigma, probs.astype(np.float32), spec.grid, vm[v], Kb, W,
                                         h, bg, n_samples=samples, near=0.5,
                                         far=float(np.hypot(*spec.grid.range_max[:2])) + 5)
        raymarch_backward(rng.standard_normal(S.shape).astype(np.float32),
                          rng.standard_normal(D.shape).astype(np.float32), cache)
    return h


def _warm_up_numba() -> None:
    """Compile (or load from Numba's cache) and run the rasterizer kernels once, so that
    no measurement includes the JIT (called in each measurement child, see _child)."""
    from ..splat.render import render, render_backward
    f = np.float32
    out, cache = render(np.array([[0, 0, 5.0]], f), np.array([[1, 0, 0, 0]], f),
                        np.full((1, 3), 0.5, f), np.array([0.5], f), np.ones((1, 18), f),
                        np.eye(4)[None], np.array([[[10.0, 0, 8], [0, 10, 8], [0, 0, 1]]]),
                        16, 16, np.zeros(18, f))
    render_backward(np.ones_like(out.semantic), np.ones_like(out.depth), np.zeros_like(out.alpha),
                    cache)


def run(args) -> int:
    from ..config import get_preset
    if args.profile:
        print_profile("img2occ step tiny profiled", *profile_step(tiny_step(args.seed), steps=3,
                                                                   top=24))
        print(format_row("img2occ step tiny, this process", peak_rss_mb=peak_rss_mb()))
        return 0
    if args.against:
        from .against import compare_against, print_comparison
        r = compare_against(args.against, against_snippet(args.repeats), rounds=max(1, args.rounds))
        print_comparison("img2occ step tiny", args.against, r)
        return 0
    presets = ["tiny"] if args.quick else [p.strip() for p in args.presets.split(",") if p.strip()]
    samples = 64 if args.quick else args.samples
    print(format_row("machine", matmul_f32_gflops=matmul_gflops(1024 if args.quick else 2048,
                                                               repeats=1 if args.quick else 3),
                     cpus=len(os.sched_getaffinity(0))))
    for name in presets:
        preset = get_preset(name)
        fwd_only = name == "paper" and args.paper == "forward"
        t, traced, rss, (tf, tb, ng, npar) = measure(lambda: _iteration(name, args.seed, fwd_only))
        what = "forward only" if fwd_only else "forward+backward"
        print(format_row(f"{name}: train iteration ({what})", seconds=tf + tb, fwd_s=tf,
                         bwd_s=tb, gaussians=ng, params=npar, peak_rss_growth_mb=rss,
                         traced_peak_mb=traced, grid="x".join(map(str, preset.grid.shape)),
                         images=f"6x{preset.images.hw[0]}x{preset.images.hw[1]}"))
        ts, tr_s, rss_s, n = measure(lambda: splat_volume(name, args.seed))
        occ = volume_scene(preset.grid, np.random.default_rng(args.seed))[2]
        print(format_row(f"{name}: gaussian splatting fwd+bwd", seconds=ts, peak_rss_growth_mb=rss_s,
                         traced_peak_mb=tr_s, gaussians=n, occupied_fraction=occ))
        frac = 1.0 if name != "paper" else 1.0 / 16
        tm, tr_m, rss_m, h = measure(lambda: raymarch_volume(name, args.seed, samples, frac))
        scale = preset.images.hw[0] / h
        tag = "" if scale == 1 else f" (extrapolated x{scale:.0f} from {h} rows)"
        print(format_row(f"{name}: ray marching fwd+bwd{tag}", seconds=tm * scale,
                         peak_rss_growth_mb=rss_m * scale, traced_peak_mb=tr_m * scale,
                         samples_per_ray=samples))
        print(format_row(f"{name}: ratio ray marching / splatting", time=tm * scale / ts,
                         peak_rss=rss_m / max(rss_s, 1e-6) * scale,
                         traced=tr_m / max(tr_s, 1e-6) * scale))
    return 0
