"""Process-wide settings applied once by the ``rwref`` command (not on import).

OpenBLAS threads that spin
--------------------------
NumPy's OpenBLAS runs a large matmul on both cores, and afterwards its worker
thread keeps spinning, waiting for the next call, for 2^28 cycles (~0.1 s)
before it sleeps. Our steps alternate BLAS calls (convolutions, linear layers)
with Numba kernels that also use both cores, so the spinning thread takes a
core from the Numba kernel that follows. :func:`quiet_blas_threads` sets
``OPENBLAS_THREAD_TIMEOUT=4`` (OpenBLAS's minimum: 2^4 cycles, i.e. sleep at
once), which OpenBLAS reads when it is loaded, so it must run before NumPy is
imported; the ``rwref`` command calls it first thing, and its pipeline stages
inherit it. Measured on 2 cores (docs/performance.md): the tiny Img2Occ step
1.56 -> 1.28 s, 30 tiny world-model steps 71 -> 66 s, the tiny AM-VAE run
54 -> 53 s; limiting OpenBLAS to one thread instead would slow the AM-VAE
(63 s). A value already in the environment is kept.

glibc's allocator and our working set
-------------------------------------
A training step allocates and frees the same large temporaries again and again
(im2col matrices, activations, their gradients: 1-30 MB each). By default
glibc serves such blocks with ``mmap`` once they pass a threshold, and gives
memory back to the kernel (``munmap``, heap trimming) as soon as it is freed.
Every step then starts on fresh pages: the kernel must fault in and zero each
4 KiB page again. Measured on the tiny AM-VAE step (2 cores,
``rwref train vae --preset tiny --steps 12``): 14.6 s of the 64.5 s run were
spent in the kernel; with the settings below, 3.4 s, and the step went from
1.92 s to 1.65 s (docs/performance.md).

:func:`tune_allocator` asks glibc (``mallopt``) to

* serve blocks up to 32 MiB (the largest threshold glibc accepts on 64-bit)
  from the heap instead of ``mmap``: ``M_MMAP_THRESHOLD``;
* keep up to 1 GiB of freed memory at the top of the heap instead of trimming
  it: ``M_TRIM_THRESHOLD``;
* grow the heap in steps of 64 MiB: ``M_TOP_PAD`` (fewer ``brk`` calls);
* never use ``mmap`` at all, so that blocks above that threshold come from the heap
  too: ``M_MMAP_MAX`` = 0. The splatting forward's pair arrays are sized by an upper
  bound (``splat.fast.pair_list``), 46 MB per thread for scene (a) of ``rwref bench
  splat``; as fresh mappings, every call faulted in and zeroed the pages it wrote
  (400-900 minor faults and 3-8 ms of system time per call). From the heap: 0 faults,
  and the two-thread compositor forward 24.0 -> 21.7 ms (docs/performance.md). The tiny AM-VAE
  run (12 steps) and Img2Occ run (15 steps) kept their time and peak RSS (1.22 ->
  1.16 GB, 1.50 -> 1.49 GB).

Freed memory is reused, not returned, so the resident size stays near its peak
for the life of the process, which for a training or evaluation run is what we
want. The same can be had without code through the environment variables
``MALLOC_MMAP_THRESHOLD_``, ``MALLOC_TRIM_THRESHOLD_``, ``MALLOC_TOP_PAD_`` and
``MALLOC_MMAP_MAX_``. (Should the heap ever fail to grow, glibc still falls back to
``mmap`` for the main heap.)
On a C library without ``mallopt`` (macOS, musl) nothing changes.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

__all__ = ["tune_allocator", "ALLOCATOR_SETTINGS", "quiet_blas_threads"]

# mallopt parameter numbers from glibc's <malloc.h>.
_M_TRIM_THRESHOLD = -1
_M_TOP_PAD = -2
_M_MMAP_THRESHOLD = -3
_M_MMAP_MAX = -4

MIB = 1 << 20
ALLOCATOR_SETTINGS = {"M_MMAP_THRESHOLD": 32 * MIB, "M_TRIM_THRESHOLD": 1024 * MIB,
                      "M_TOP_PAD": 64 * MIB, "M_MMAP_MAX": 0}
_PARAMS = {"M_MMAP_THRESHOLD": _M_MMAP_THRESHOLD, "M_TRIM_THRESHOLD": _M_TRIM_THRESHOLD,
           "M_TOP_PAD": _M_TOP_PAD, "M_MMAP_MAX": _M_MMAP_MAX}


def tune_allocator() -> dict:
    """Apply :data:`ALLOCATOR_SETTINGS` with glibc's ``mallopt``.

    Returns ``{setting: accepted}``; empty when the C library has no
    ``mallopt``. Safe to call more than once.
    """
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return {}
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return {name: bool(mallopt(_PARAMS[name], value)) for name, value in ALLOCATOR_SETTINGS.items()}


def quiet_blas_threads() -> bool:
    """Ask OpenBLAS to put idle threads to sleep at once (see the module docstring).

    Returns True if the setting can still take effect: NumPy (and so OpenBLAS)
    has not been imported yet in this process.
    """
    os.environ.setdefault("OPENBLAS_THREAD_TIMEOUT", "4")
    return "numpy" not in sys.modules
