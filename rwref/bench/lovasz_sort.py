"""The Lovász loss's sort (Eq. 19): packed 64-bit keys against NumPy's stable argsort.

``rwref.nn.lovasz.descending_order`` gives exactly ``np.argsort(-e, kind="stable")``
for float32 errors, by sorting keys ``(0xFFFFFFFF - bits(e)) << 32 | index``. Both
are timed here in the same run, on errors shaped like the tiny tokenizer's (one
class column of a batch of 2 grids of 100 x 100 x 8 voxels, a confident model:
most errors tiny, a few large), and the whole Lovász forward with each sort.
"""

from __future__ import annotations

import numpy as np

from .common import format_row, peak_traced_mb, time_call


def _errors(rng, n: int) -> np.ndarray:
    fg = (rng.random(n) < 0.05).astype(np.float32)
    p = np.where(fg > 0, 1 - rng.random(n) ** 6, rng.random(n) ** 6).astype(np.float32)
    return np.abs(fg - p)


def bench_lovasz_sort(n: int, classes: int, repeats: int) -> dict:
    from ..nn import lovasz as lov
    rng = np.random.default_rng(0)
    e = _errors(rng, n)
    fast = time_call(lambda: lov.descending_order(e), repeats=repeats).best_s
    stable = time_call(lambda: np.argsort(-e, kind="stable"), repeats=repeats).best_s
    if not np.array_equal(lov.descending_order(e), np.argsort(-e, kind="stable")):
        raise RuntimeError("descending_order differs from the stable argsort")
    labels = rng.integers(0, classes, size=n)
    logits = rng.standard_normal((n, classes)).astype(np.float32) * 3
    logits[np.arange(n), labels] += 4
    probs = np.exp(logits - logits.max(1, keepdims=True))
    probs = np.clip(probs / probs.sum(1, keepdims=True), 0, 1).astype(np.float32)
    loss_fast = time_call(lambda: lov.lovasz_softmax_forward(probs, labels),
                          repeats=repeats).best_s
    original = lov.descending_order
    try:
        lov.descending_order = lambda err: np.argsort(-err, kind="stable")
        loss_stable = time_call(lambda: lov.lovasz_softmax_forward(probs, labels),
                                repeats=repeats).best_s
    finally:
        lov.descending_order = original
    peak = peak_traced_mb(lambda: lov.lovasz_softmax_forward(probs, labels))
    return {"sort_s": fast, "stable_sort_s": stable, "loss_s": loss_fast,
            "stable_loss_s": loss_stable, "peak_mb": peak}


def print_rows(quick: bool, repeats: int) -> None:
    n = 20_000 if quick else 2 * 100 * 100 * 8
    r = bench_lovasz_sort(n, 18, repeats)
    print(format_row(f"lovasz sort N={n} (one class)", packed_keys_s=r["sort_s"],
                     stable_argsort_s=r["stable_sort_s"],
                     ratio=r["stable_sort_s"] / r["sort_s"]))
    print(format_row(f"lovasz forward N={n} C=18", packed_keys_s=r["loss_s"],
                     stable_argsort_s=r["stable_loss_s"],
                     ratio=r["stable_loss_s"] / r["loss_s"], peak_mb=r["peak_mb"]))
