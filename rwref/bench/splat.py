"""``rwref bench splat``: the Gaussian rasterizer (EWA projection + tile binning + Eq. 4-5).

Two scenes:

(a) ``random``: 20k random Gaussians in front of one 352 x 192 camera.
(b) ``voxels``: Occ3D geometry, 200 x 200 x 16 anchors of 0.4 m over
    [-40, -40, -1, 40, 40, 5.4] m, occupied ~5-10 % (a ground layer plus random
    boxes). Opacity comes from occupancy (0.9 occupied, 0 free); a free anchor
    can never pass the 1/255 alpha test, so only occupied anchors are passed to
    render(). Six cameras in a nuScenes-like ring (yaws 0, +-55, +-110, 180
    degrees, fx = 0.55 W, 1.5 m above the ego origin), 352 x 192 each.

For each scene it prints the forward and backward time of render() and of the
compositor alone, the Gaussian-pixel pairs evaluated, ns per pair, peak RSS
and traced MB, the 1-thread vs 2-thread scaling of the Numba kernels, and the
ratio NumPy-reference time / Numba time measured in the same run on a cropped
window of scene (a) (the reference is too slow for the full images). The tile
binning, the camera pre-cull and the EWA projection (forward + backward of every
camera, on the candidates render() projects) are also timed against their NumPy
twins on the full scene, with their traced peak memory.

``--against REV``: render() forward + backward of scene (b), all six cameras, of this
checkout against the commit REV, timed in alternating subprocesses (``against.py``);
prints old / new. A change that only moves code must show a ratio of 1 within noise.
"""

from __future__ import annotations

import numpy as np

import gc
import os
import time

from .common import format_row, peak_rss_mb, peak_traced_mb, set_numba_threads

__all__ = ["add_arguments", "run", "ring_rig", "random_scene", "voxel_scene"]

NUSCENES_YAWS_DEG = (0.0, -55.0, 55.0, 180.0, -110.0, 110.0)   # FRONT, F_RIGHT, F_LEFT, BACK, ...


def add_arguments(parser) -> None:
    parser.add_argument("--quick", action="store_true", help="1 repeat, smaller crop (< 40 s)")
    parser.add_argument("--scene", choices=["all", "random", "voxels"], default="all")
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    parser.add_argument("--channels", type=int, default=18, help="semantic channels C")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--against", metavar="REV", default=None,
                        help="time scene (b)'s render forward+backward against commit REV")
    parser.add_argument("--rounds", type=int, default=3, help="alternations for --against")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per subprocess "
                        "(--against)")


# One render() forward + backward of scene (b), six cameras; both trees must be able to run it,
# so it uses only the public render API and this file's scene builders.
STEP_SNIPPET = """
import json, time
import numpy as np
from rwref.bench.splat import ring_rig, voxel_scene
from rwref.splat.render import render, render_backward
rng = np.random.default_rng(0)
(means, quats, scales, opac, colors), _ = voxel_scene(rng, 18, np.float32)
viewmats, Ks = ring_rig(352, 192)
bg = np.zeros(18, np.float32); bg[-1] = 1.0
def step():
    out, cache = render(means, quats, scales, opac, colors, viewmats, Ks, 352, 192, bg,
                        backend="numba")
    render_backward(np.ones_like(out.semantic), np.ones_like(out.depth), np.ones_like(out.alpha),
                    cache)
step(); step()
best = float("inf")
for _ in range(REPEATS):
    t0 = time.perf_counter(); step(); best = min(best, time.perf_counter() - t0)
print(json.dumps({"step_s": best}))
"""


def ring_rig(width: int, height: int, yaws_deg=NUSCENES_YAWS_DEG, fx_frac: float = 0.55,
             cam_height: float = 1.5):
    """viewmats (V, 4, 4) world->camera (OpenCV) and Ks (V, 3, 3) for a ring of cameras.

    The world is the ego frame (x forward, y left, z up). A camera with yaw psi
    looks along (cos psi, sin psi, 0); its x axis (right) is (sin psi, -cos psi, 0)
    and its y axis (down) is (0, 0, -1).
    """
    V = len(yaws_deg)
    viewmats = np.zeros((V, 4, 4))
    eye = np.array([0.0, 0.0, cam_height])
    for v, yaw in enumerate(np.deg2rad(np.asarray(yaws_deg, float))):
        R = np.array([[np.sin(yaw), -np.cos(yaw), 0.0],
                      [0.0, 0.0, -1.0],
                      [np.cos(yaw), np.sin(yaw), 0.0]])
        viewmats[v, :3, :3] = R
        viewmats[v, :3, 3] = -R @ eye
        viewmats[v, 3, 3] = 1.0
    f = fx_frac * width
    K = np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])
    return viewmats, np.repeat(K[None], V, axis=0)


def _random_quats(rng, n):
    q = rng.standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _one_hot_colors(rng, n, channels, labels=None):
    labels = rng.integers(0, channels, n) if labels is None else labels
    colors = np.zeros((n, channels))
    colors[np.arange(n), labels] = 1.0
    return colors


def random_scene(rng, n: int = 20_000, channels: int = 18, dtype=np.float32):
    """n Gaussians in a camera frustum 2-40 m ahead (camera 0 of ring_rig looks along +x)."""
    depth = rng.uniform(2.0, 40.0, n)
    means = np.stack([depth, rng.uniform(-0.9, 0.9, n) * depth, 1.5 + rng.uniform(-0.5, 0.5, n)
                      * depth], axis=1)
    scales = np.exp(rng.uniform(np.log(0.05), np.log(0.6), (n, 3)))
    arrays = (means, _random_quats(rng, n), scales, rng.uniform(0.05, 0.95, n),
              _one_hot_colors(rng, n, channels))
    return tuple(a.astype(dtype) for a in arrays)


def voxel_scene(rng, channels: int = 18, dtype=np.float32, n_boxes: int = 40):
    """Occupied anchors of an Occ3D grid: the ground layer (k = 1) plus random boxes."""
    lo, size, shape = np.array([-40.0, -40.0, -1.0]), 0.4, (200, 200, 16)
    occ = np.zeros(shape, np.int64)                       # class + 1, 0 = free
    occ[:, :, 1] = 11                                     # driveable surface
    for _ in range(n_boxes):
        c = rng.integers(0, 200, 2)
        if np.abs(c - 100).max() < 8:                     # keep the ego's own cell free
            continue
        half = rng.integers(2, 9, 2)                      # 1.6-7.2 m boxes
        top = rng.integers(4, 12)                         # 0.8-4 m tall
        occ[max(c[0] - half[0], 0):c[0] + half[0], max(c[1] - half[1], 0):c[1] + half[1],
            2:top] = rng.integers(1, channels - 1)
    ijk = np.argwhere(occ > 0)
    means = lo + (ijk + 0.5) * size
    n = ijk.shape[0]
    labels = occ[tuple(ijk.T)] - 1
    arrays = (means, np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), np.full((n, 3), 0.5 * size),
              np.full(n, 0.9), _one_hot_colors(rng, n, channels, labels))
    return tuple(a.astype(dtype) for a in arrays), occ.size


def _time(fn, repeats: int, warmup: int = 1):
    """Best wall time and best CPU time (all threads) of fn() in seconds.

    On a loaded machine wall > CPU / threads: the CPU column shows the work done.
    """
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeats):
        gc.collect()
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu)


def _settle(fn, seconds: float) -> int:
    """Call fn() untimed until ``seconds`` have passed (at least once); returns the calls.

    Run before a scene's timed rows. On this 2-core VM, after a second or more with one
    thread busy, the first ~0.5 s of two-thread calls ran at about one-thread speed
    (render, the compositor alone, and now and then a pure arithmetic kernel alike;
    docs/performance.md)."""
    calls, t_end = 0, time.perf_counter() + seconds
    while calls == 0 or time.perf_counter() < t_end:
        fn()
        calls += 1
    return calls


def _time_threads(fn, threads, repeats: int, min_s: float = 0.0) -> dict:
    """{t: (best wall, best CPU)} of fn() at each thread count t, the counts taken in turn
    call by call (1, 2, 1, 2, ...) for at least ``repeats`` rounds and ``min_s`` seconds.

    Alternating puts both counts of a scaling ratio under the same machine conditions.
    Timed one block after the other, ~10 s apart, the ratio moved by +-0.1 between runs
    with the machine's phases."""
    for t in threads:                                      # one untimed call each
        set_numba_threads(t)
        fn()
    wall = {t: [] for t in threads}
    cpu = {t: [] for t in threads}
    t_end = time.perf_counter() + min_s
    while len(wall[threads[0]]) < repeats or (time.perf_counter() < t_end
                                             and len(wall[threads[0]]) < 100):
        for t in threads:
            set_numba_threads(t)
            gc.collect()
            w0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall[t].append(time.perf_counter() - w0)
            cpu[t].append(time.process_time() - c0)
    return {t: (min(wall[t]), min(cpu[t])) for t in threads}


def _composite_inputs(gaussians, viewmats, Ks, width, height):
    """Project once per camera: the compositor's inputs, one tuple per camera.

    As in render(), each camera gets only its candidates (``camera_candidates``, the
    pre-cull): the Gaussians it drops would be culled by the projection anyway (radii
    0), so the pairs are the same, but checking, binning and zeroing the gradients of
    every Gaussian of the scene in every camera is work render() never does
    (docs/performance.md has the rows both ways.)"""
    from ..splat.projection import camera_candidates, project_forward
    means, quats, scales, opac, colors = gaussians
    dt = means.dtype
    inputs = []
    for v in range(viewmats.shape[0]):
        idx = camera_candidates(means, scales, viewmats[v], Ks[v], width, height, 0.01, 1e10)
        p, _ = project_forward(means[idx], quats[idx], scales[idx], viewmats[v], Ks[v], width,
                               height)
        inputs.append((p.means2d.astype(dt), p.conics.astype(dt),
                       (opac if opac.ndim == 1 else opac[v])[idx],
                       (colors if colors.ndim == 2 else colors[v])[idx], p.depths.astype(dt),
                       p.radii))
    return inputs


def _composite_all(backend, inputs, width, height, background):
    return [backend.composite_forward(*x, width, height, background) for x in inputs]


def _cotangents(results):
    """All-ones cotangents of every camera, made once: not part of the timed backward."""
    return [(np.ones_like(o.image), np.ones_like(o.depth), np.ones_like(o.alpha))
            for o, _ in results]


def _composite_all_backward(backend, results, cotangents):
    return [backend.composite_backward(*cot, c) for cot, (_, c) in zip(cotangents, results)]


def _bench_scene(label, gaussians, viewmats, Ks, width, height, background, repeats, threads,
                 settle_s: float = 1.0, window_s: float = 2.0):
    from ..splat.fast import composite_numba
    from ..splat.render import render, render_backward

    def fwd():
        return render(*gaussians, viewmats, Ks, width, height, background)
    out, cache = fwd()
    cot = [np.ones_like(x) for x in out]
    inputs = _composite_inputs(gaussians, viewmats, Ks, width, height)
    results = _composite_all(composite_numba, inputs, width, height, background)
    cots = _cotangents(results)
    pairs_f = sum(int(c.n_visited.sum()) for _, c in results)
    pairs_b = sum(int(c.last_count.sum()) for _, c in results)
    isects = sum(int(c.bins.flatten_ids.size) for _, c in results)
    print(format_row(f"{label}: scene", gaussians=gaussians[0].shape[0], cameras=viewmats.shape[0],
                     image=f"{width}x{height}", channels=gaussians[4].shape[-1],
                     intersections=isects, pairs_fwd=pairs_f, pairs_bwd=pairs_b))
    _bench_binning(label, inputs, width, height, repeats)
    _bench_projection(label, gaussians, viewmats, Ks, width, height, repeats)
    set_numba_threads(max(threads))
    _settle(lambda: render_backward(*cot, fwd()[1]), settle_s)
    rows = {name: _time_threads(fn, threads, repeats, window_s) for name, fn in (
        ("rf", fwd), ("rb", lambda: render_backward(*cot, cache)),
        ("cf", lambda: _composite_all(composite_numba, inputs, width, height, background)),
        ("cb", lambda: _composite_all_backward(composite_numba, results, cots)))}
    times = {}
    for t in threads:
        (rf, rf_cpu), (rb, rb_cpu), (cf, cf_cpu), (cb, cb_cpu) = (rows[k][t]
                                                                  for k in ("rf", "rb", "cf", "cb"))
        times[t] = (rf, rb, cf, cb)
        print(format_row(f"{label}: render numba {t} thr", fwd_s=rf, bwd_s=rb, fwd_bwd_s=rf + rb,
                         cpu_fwd_s=rf_cpu, cpu_bwd_s=rb_cpu, rss_mb=peak_rss_mb()))
        print(format_row(f"{label}: composite numba {t} thr", fwd_s=cf, bwd_s=cb, cpu_fwd_s=cf_cpu,
                         cpu_bwd_s=cb_cpu, ns_per_pair_fwd=cf / max(pairs_f, 1) * 1e9,
                         ns_per_pair_bwd=cb / max(pairs_b, 1) * 1e9))
    if len(threads) > 1:
        a, b = times[threads[0]], times[threads[-1]]
        print(format_row(f"{label}: scaling {threads[0]}->{threads[-1]} thr",
                         render_fwd=a[0] / b[0], render_bwd=a[1] / b[1], composite_fwd=a[2] / b[2],
                         composite_bwd=a[3] / b[3]))
    traced = peak_traced_mb(lambda: render_backward(*cot, fwd()[1]))
    print(format_row(f"{label}: memory", traced_fwd_bwd_mb=traced, peak_rss_mb=peak_rss_mb()))


def _bench_binning(label, inputs, width, height, repeats):
    """Tile binning of every camera: the Numba counting sort against the NumPy reference."""
    from ..splat.tiles import bin_gaussians
    from ..splat.fast.tiles_numba import bin_gaussians_numba
    cams = [(x[0], x[5], x[4]) for x in inputs]            # means2d, radii, depths

    def all_cameras(binner):
        return [binner(m, r, d, width, height) for m, r, d in cams]
    _twin_row(f"{label}: tile binning", lambda: all_cameras(bin_gaussians),
              lambda: all_cameras(bin_gaussians_numba), repeats, cameras=len(cams))


def _twin_row(name, numpy_fn, numba_fn, repeats, **fields):
    """One row: NumPy twin vs Numba twin (and the Numba twin on one thread), wall time
    and traced peak memory."""
    import numba
    tn, tb = _time(numpy_fn, repeats)[0], _time(numba_fn, repeats)[0]
    old = set_numba_threads(1)
    try:
        t1 = _time(numba_fn, repeats)[0]
    finally:
        numba.set_num_threads(old)
    print(format_row(name, **fields, numpy_s=tn, numba_s=tb, ratio=tn / tb, numba_1thr_s=t1,
                     numpy_peak_mb=peak_traced_mb(numpy_fn),
                     numba_peak_mb=peak_traced_mb(numba_fn)))


def _bench_projection(label, gaussians, viewmats, Ks, width, height, repeats):
    """render()'s pre-cull of every camera, then the EWA projection forward + backward of
    every camera on its candidates: the Numba twins against the NumPy references."""
    from ..splat.fast.projection_numba import (camera_candidates_numba,
                                                   project_backward_numba, project_forward_numba)
    from ..splat.projection import (ProjectedCotangents, camera_candidates, project_backward,
                                        project_forward)
    means, quats, scales = gaussians[:3]
    V = viewmats.shape[0]

    def candidates(fn):
        return [fn(means, scales, viewmats[v], Ks[v], width, height, 0.01, 1e10)
                for v in range(V)]
    _twin_row(f"{label}: camera candidates", lambda: candidates(camera_candidates),
              lambda: candidates(camera_candidates_numba), repeats, cameras=V)
    cams = []
    for v, idx in enumerate(candidates(camera_candidates)):
        cot = ProjectedCotangents(*(np.ones((idx.size, k)) for k in (2, 3)), np.ones(idx.size))
        cams.append((means[idx], quats[idx], scales[idx], viewmats[v], Ks[v], cot))

    def project_all(fwd, bwd):
        for m, q, s, vm, K, cot in cams:
            bwd(cot, fwd(m, q, s, vm, K, width, height)[1])
    _twin_row(f"{label}: projection fwd+bwd", lambda: project_all(project_forward,
                                                                 project_backward),
              lambda: project_all(project_forward_numba, project_backward_numba), repeats,
              cameras=V, gaussians=sum(c[0].shape[0] for c in cams))


def _bench_ratio(gaussians, viewmats, Ks, full_size, crop, background, repeats):
    """NumPy reference vs Numba compositor on a crop of scene (a), same run."""
    from ..splat import composite
    from ..splat.fast import composite_numba
    wc, hc = crop
    K = Ks[:1].copy()
    K[0, 0, 2] -= (full_size[0] - wc) / 2.0      # the window at the full image's centre
    K[0, 1, 2] -= (full_size[1] - hc) / 2.0
    inputs = _composite_inputs(gaussians, viewmats[:1], K, wc, hc)
    res = {}
    for name, backend in (("numpy", composite), ("numba", composite_numba)):
        results = _composite_all(backend, inputs, wc, hc, background)
        reps, warm = (1, 0) if name == "numpy" else (repeats, 1)
        f, f_cpu = _time(lambda: _composite_all(backend, inputs, wc, hc, background), reps, warm)
        cots = _cotangents(results)
        b, b_cpu = _time(lambda: _composite_all_backward(backend, results, cots), reps, warm)
        res[name] = (f, b)
        pairs = sum(int(c.n_visited.sum()) for _, c in results)
        print(format_row(f"ratio crop {wc}x{hc}: {name}", fwd_s=f, bwd_s=b, cpu_fwd_s=f_cpu,
                         cpu_bwd_s=b_cpu, pairs_fwd=pairs))
    (nf, nb), (kf, kb) = res["numpy"], res["numba"]
    print(format_row(f"ratio crop {wc}x{hc}: numpy/numba", fwd=nf / kf, bwd=nb / kb,
                     fwd_bwd=(nf + nb) / (kf + kb)))


def run(args) -> int:
    import numba
    if args.against:
        from .against import compare_against, print_comparison
        snippet = STEP_SNIPPET.replace("REPEATS", str(max(1, args.repeats)))
        r = compare_against(args.against, snippet, rounds=max(1, args.rounds))
        print_comparison("(b) voxels render fwd+bwd, 6 cameras", args.against, r)
        return 0
    rng = np.random.default_rng(args.seed)
    dtype = np.dtype(args.dtype)
    repeats = 1 if args.quick else 5
    settle = 0.3 if args.quick else 1.0     # seconds of untimed two-thread calls per scene
    window = 0.0 if args.quick else 2.0     # seconds of timed rounds per row, at least
    max_threads = numba.config.NUMBA_NUM_THREADS
    threads = sorted({1, min(2, max_threads)})
    old = numba.get_num_threads()
    print(f"# rwref bench splat: numba {numba.__version__}, {max_threads} threads available, "
          f"dtype {dtype}, C={args.channels}, load average {os.getloadavg()[0]:.1f}; "
          "timings on a shared machine are noisy (compare wall with cpu)")
    print(f"# render/composite rows: {settle:g} s of untimed calls first, then the thread counts "
          f"in turn call by call, best of at least {repeats} rounds"
          f"{f' and {window:g} s' if window else ''}")
    print("# pairs = Gaussian-pixel pairs of the contract: per pixel, the tile-list entries "
          "visited until it stops (fwd: sum n_visited; bwd: sum last_count)")
    bg = np.zeros(args.channels, dtype)
    bg[-1] = 1.0                             # the "free/sky" channel
    W, H = 352, 192
    viewmats, Ks = ring_rig(W, H)
    try:
        if args.scene in ("all", "random"):
            scene = random_scene(rng, 20_000, args.channels, dtype)
            _bench_scene("(a) random", scene, viewmats[:1], Ks[:1], W, H, bg, repeats, threads,
                         settle, window)
            set_numba_threads(max(threads))
            _bench_ratio(scene, viewmats, Ks, (W, H), (96, 64) if args.quick else (176, 96), bg,
                         repeats)
        if args.scene in ("all", "voxels"):
            scene, anchors = voxel_scene(rng, args.channels, dtype)
            print(format_row("(b) voxels: occupancy", anchors=anchors, occupied=scene[0].shape[0],
                             fraction=scene[0].shape[0] / anchors))
            _bench_scene("(b) voxels", scene, viewmats, Ks, W, H, bg, repeats, threads,
                         settle, window)
    finally:
        numba.set_num_threads(old)
    return 0
