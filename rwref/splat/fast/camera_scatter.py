"""A camera's rows of the scene: ``a[idx]`` (render forward) and ``dst[idx] += src``
(render backward).

render() gives each camera only its candidates, the Gaussians ``idx`` that can reach its
image (``projection.camera_candidates``), so the backward of camera v returns gradients for
those rows only and adds them into the scene's gradient arrays:

    dst[idx[i]] += src[i]        i = 0 .. len(idx) - 1, idx strictly increasing

The NumPy twin is that line (fancy indexing). The Numba twin is a plain loop: at the
bench's (b) scene (6 cameras, ~15k candidates each, 33 gradient values per Gaussian)
NumPy's gather-add-scatter took 11.4 ms of a 102 ms two-thread render backward, all of
it serial (docs/performance.md). Both add in float64 when dst is float64;
each row is touched once, so the two agree bitwise.

The forward's gather ``a[idx]`` has the same two twins: ``np.take`` (5-10x faster than
fancy indexing for these narrow rows) and a loop split over the threads, which only
pays for wide rows: ``np.take`` of the 18 colour channels into the (b) scene's 6 cameras
is ~1 ms of serial work in a ~70 ms two-thread render forward.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

__all__ = ["add_rows_numpy", "add_rows_numba", "take_rows_numpy", "take_rows_numba"]


def _check(dst, idx, src):
    if idx.ndim != 1 or idx.dtype.kind not in "iu":
        raise ValueError(f"idx: expected a 1-D integer array, got {idx.dtype} {idx.shape}")
    if src.shape != (idx.shape[0],) + dst.shape[1:]:
        raise ValueError(f"src: expected shape {(idx.shape[0],) + dst.shape[1:]}, "
                         f"got {src.shape}")
    if idx.size:
        if idx[0] < 0 or idx[-1] >= dst.shape[0]:
            raise ValueError(f"idx: rows must lie in [0, {dst.shape[0]}), got "
                             f"[{idx[0]}, {idx[-1]}]")
        if not np.all(idx[1:] > idx[:-1]):
            raise ValueError("idx: expected strictly increasing rows (no repeats)")


def add_rows_numpy(dst, idx, src) -> None:
    """dst[idx] += src in place (the reference)."""
    _check(dst, idx, src)
    dst[idx] += src


@njit(cache=True, inline="always")
def _add_row_range(dst, idx, src, lo, hi):
    for i in range(lo, hi):
        r = idx[i]
        for j in range(src.shape[1]):
            dst[r, j] += src[i, j]


@njit(cache=True)
def _add_rows_kernel(dst, idx, src):
    _add_row_range(dst, idx, src, 0, idx.shape[0])


_CHUNK = 2048                   # rows per parallel task
PARALLEL_MIN_ROWS = 4096        # below this, waking the second thread costs more


@njit(cache=True, parallel=True)
def _add_rows_parallel(dst, idx, src):
    # Race-free: idx is strictly increasing (checked), so no two rows of src share a
    # row of dst, and each dst row gets exactly one add: the same bits as the serial loop.
    # Two threads: 0.21 -> 0.08 ms for a (16k, 18) camera gradient.
    n = idx.shape[0]
    for c in prange((n + _CHUNK - 1) // _CHUNK):
        _add_row_range(dst, idx, src, c * _CHUNK, min(n, (c + 1) * _CHUNK))


def add_rows_numba(dst, idx, src, parallel: bool | None = None) -> None:
    """dst[idx] += src in place (the fast twin; dst must be C-contiguous). ``parallel``:
    split the rows over the threads (default: for PARALLEL_MIN_ROWS rows or more)."""
    _check(dst, idx, src)
    if not dst.flags.c_contiguous:
        raise ValueError("dst: expected a C-contiguous array")
    k = int(np.prod(dst.shape[1:], dtype=np.int64))
    if parallel is None:
        parallel = idx.shape[0] >= PARALLEL_MIN_ROWS
    kernel = _add_rows_parallel if parallel else _add_rows_kernel
    kernel(dst.reshape(dst.shape[0], k), idx, np.ascontiguousarray(src).reshape(src.shape[0], k))


def _check_take(a, idx):
    if idx.ndim != 1 or idx.dtype.kind not in "iu":
        raise ValueError(f"idx: expected a 1-D integer array, got {idx.dtype} {idx.shape}")
    if idx.size and (idx.min() < 0 or idx.max() >= a.shape[0]):
        raise ValueError(f"idx: rows must lie in [0, {a.shape[0]}), got "
                         f"[{idx.min()}, {idx.max()}]")


def take_rows_numpy(a, idx):
    """a[idx] along axis 0, a new array (the reference)."""
    _check_take(a, idx)
    return np.take(a, idx, axis=0)


@njit(cache=True, parallel=True)
def _take_rows_parallel(a, idx, out):
    n = idx.shape[0]
    for c in prange((n + _CHUNK - 1) // _CHUNK):
        for i in range(c * _CHUNK, min(n, (c + 1) * _CHUNK)):
            r = idx[i]
            for j in range(a.shape[1]):
                out[i, j] = a[r, j]


TAKE_PARALLEL_MIN_WIDTH = 8     # values per row; narrower rows: np.take is faster


def take_rows_numba(a, idx, parallel: bool | None = None):
    """a[idx] along axis 0, a new C-contiguous array (the fast twin). ``parallel``: split
    the rows over the threads; by default only with two threads or more, for
    PARALLEL_MIN_ROWS rows or more of at least TAKE_PARALLEL_MIN_WIDTH values. Otherwise
    it is ``np.take``, which is faster on one thread and for narrow rows: (15k of 62k
    rows, float32) 0.16 -> 0.06 ms for 18 columns on two threads, but 0.012 against
    0.026 ms for 4."""
    _check_take(a, idx)
    if parallel is None:
        parallel = (numba.get_num_threads() > 1 and idx.shape[0] >= PARALLEL_MIN_ROWS
                    and int(np.prod(a.shape[1:], dtype=np.int64)) >= TAKE_PARALLEL_MIN_WIDTH)
    if not parallel:
        return np.take(a, idx, axis=0)
    flat = np.ascontiguousarray(a).reshape(a.shape[0], -1)
    out = np.empty((idx.shape[0], flat.shape[1]), a.dtype)
    _take_rows_parallel(flat, idx, out)
    return out.reshape((idx.shape[0],) + a.shape[1:])
