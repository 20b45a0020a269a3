"""Shared benchmark helpers: wall-clock timing, peak memory, the matmul yardstick.

Every benchmark prints a ratio against a baseline measured *in the same run*
(the NumPy twin, or the machine's float32 matmul rate), so numbers from
different machines stay comparable.
"""

from __future__ import annotations

import gc
import os
import resource
import time
import tracemalloc
from dataclasses import dataclass

import numpy as np

__all__ = ["Timing", "time_call", "peak_traced_mb", "peak_rss_mb", "matmul_gflops",
           "set_numba_threads", "format_row", "cpu_description", "machine_header", "profile_step",
           "print_profile"]

# The vector extensions that decide how fast the kernels and BLAS run, as /proc/cpuinfo
# names them.
VECTOR_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl",
                "avx512_vnni", "avx512_bf16", "amx_tile")


@dataclass
class Timing:
    best_s: float
    mean_s: float
    repeats: int


def time_call(fn, repeats: int = 3, warmup: int = 1) -> Timing:
    """Best and mean wall time of ``fn()`` over ``repeats`` runs after ``warmup``."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        gc.collect()
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return Timing(min(times), sum(times) / len(times), repeats)


def peak_traced_mb(fn) -> float:
    """Peak Python+NumPy heap allocated during ``fn()`` (tracemalloc), in MB.

    NumPy reports its array buffers to tracemalloc, so this is the peak of the
    arrays a call allocates; Numba's own allocations inside kernels are
    included when they go through NumPy's allocator (np.empty in njit does).
    """
    gc.collect()
    tracemalloc.start()
    try:
        fn()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak / 1e6


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, in MB (Linux: KiB units)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def matmul_gflops(n: int = 2048, repeats: int = 3) -> float:
    """The machine's float32 n x n matmul rate (GFLOP/s), measured now."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((n, n), dtype=np.float32)
    b = rng.standard_normal((n, n), dtype=np.float32)
    t = time_call(lambda: a @ b, repeats=repeats, warmup=1)
    return 2.0 * n ** 3 / t.best_s / 1e9


def set_numba_threads(n: int) -> int:
    """Set numba's thread count (bounded by NUMBA_NUM_THREADS); returns the old one."""
    import numba
    old = numba.get_num_threads()
    numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))
    return old


def format_row(name: str, **fields) -> str:
    parts = [f"{name:<36}"]
    for k, v in fields.items():
        if isinstance(v, float):
            parts.append(f"{k}={v:.4g}")
        else:
            parts.append(f"{k}={v}")
    return "  ".join(parts)


def cpu_description() -> dict:
    """{"model", "vector"} of this machine's CPU (Linux /proc/cpuinfo; "unknown" elsewhere)."""
    model, flags = "unknown", set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and model == "unknown":
                    model = value.strip()
                elif key.strip() == "flags" and not flags:
                    flags = set(value.split())
    except OSError:
        pass
    return {"model": model, "vector": " ".join(v for v in VECTOR_FLAGS if v in flags) or "unknown"}


def machine_header(yardstick: bool = True) -> str:
    """One line naming the CPU, its vector extensions, cores, threads, BLAS and the
    float32 matmul rate now (the yardstick that makes figures comparable across machines)."""
    import numba
    cpu = cpu_description()
    try:
        blas = np.__config__.CONFIG["Build Dependencies"]["blas"]["name"]
    except (AttributeError, KeyError, TypeError):
        blas = "unknown"
    fields = dict(cpu=cpu["model"], vector=cpu["vector"], cores=cpu_count(),
                  numba_threads=numba.get_num_threads(), blas=blas)
    if yardstick:
        fields["matmul_gflops_f32"] = round(matmul_gflops(1024), 1)
    return "machine  " + "  ".join(f"{k}={v}" for k, v in fields.items())


def cpu_count() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def profile_step(step, steps: int = 3, top: int = 18):
    """cProfile's own time per function over ``steps`` calls of ``step`` (after one warm-up).

    Returns ([(function, calls per step, seconds per step, share of the step)] for the
    ``top`` functions by own time, the mean step time). Own time means a function's time
    without its callees, so ``linear_forward`` and ``linear_backward`` are separate rows and
    the shares add up to at most 1.
    """
    import cProfile
    import pstats
    step()
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    for _ in range(steps):
        step()
    prof.disable()
    total = (time.perf_counter() - t0) / steps
    rows = []
    for (path, _line, fn), (_, calls, own, _, _) in pstats.Stats(prof).stats.items():
        where = path.split("rwref/")[-1] if "rwref/" in path else ""
        rows.append((f"{where}:{fn}" if where else fn, calls / steps, own / steps))
    rows.sort(key=lambda r: -r[2])
    return [(name, calls, sec, sec / total) for name, calls, sec in rows[:top]], total


def print_profile(label: str, rows, total: float) -> None:
    """The table of ``profile_step``, one function per line."""
    print(format_row(label, step_s=total))
    for name, calls, sec, share in rows:
        print(f"  {name:<58} calls={calls:<6.0f} ms={sec * 1e3:8.2f}  share={share:6.1%}")
