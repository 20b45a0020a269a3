"""Lovász-softmax loss (Berman, Triki & Blaschko, CVPR 2018), the L_lovasz of Eq. 19.

A convex, piecewise-linear surrogate of the Jaccard (IoU) loss, evaluated on
class probabilities. Derivation and the brute-force definition used by the
tests: ``docs/derivations/lovasz.md``.

Shapes: probs (N, C) in [0, 1] (a softmax output; rows need not be checked to
sum to 1), labels (N,) int in [0, C) or ``ignore_index``.

Forward, for each class c (entries with label == ignore_index are dropped first):

    fg[n]  = 1 if labels[n] == c else 0                 foreground indicator
    e[n]   = |fg[n] - probs[n, c]|                      the error of entry n
    pi     = argsort(e, descending)                     e[pi[0]] >= e[pi[1]] >= ...
    G      = sum_n fg[n]                                (ground-truth size)
    I_i    = G - sum_{k<=i} fg[pi[k]]                   intersection if the top i+1 are wrong
    U_i    = G + sum_{k<=i} (1 - fg[pi[k]])             union        if the top i+1 are wrong
    J_i    = 1 - I_i / U_i                              Jaccard loss of the top-(i+1) set
    g[0]   = J_0,   g[i] = J_i - J_{i-1}                the Lovász gradient (sorted order)
    loss_c = sum_i e[pi[i]] g[i]                        the Lovász extension of J at e

(U_i >= 1 always: the first sorted entry is either foreground, then G >= 1,
or background, then it adds 1.) The loss is the mean of loss_c over the class
set: ``classes="present"`` takes the classes with G >= 1 among the kept
entries (loss 0 if there is none), ``classes="all"`` takes all C classes (an
absent class then contributes max_n probs[n, c]).

Backward (the sorted order pi and the indicators fg are locally constant, so
loss_c is linear in e between kinks):

    dloss_c / de[pi[i]] = g[i]     ->   gamma[n, c] = g[rank of n]   (original order)
    de[n] / dprobs[n, c] = -sign(fg[n] - probs[n, c])
    dprobs[n, c] = -dloss * sign(fg[n] - probs[n, c]) * gamma[n, c] / |class set|

Non-differentiable points (the backward returns the one-sided subgradient
given by the tie-break of ``np.argsort(kind="stable")`` and ``sign(0) = 0``):

* ties in the sort: e[n] == e[m] for a foreground n and a background m of the
  same class (swapping them changes g). Ties between two foreground (or two
  background) entries are harmless: swapping them leaves g unchanged.
* e[n] == 0, i.e. a perfect prediction probs[n, c] == fg[n] (the kink of |.|).
* the class set itself is discrete: a class entering or leaving "present" is a
  change of labels, not of probs, so it is not a point in probs-space.

Tests keep inputs a margin away from the first two.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array, check_in_range
from .cross_entropy import check_labels, check_scalar_cotangent

__all__ = ["lovasz_softmax_forward", "lovasz_softmax_backward", "LovaszCache", "LovaszGrads",
           "lovasz_grad_sorted", "lovasz_class_terms", "descending_order"]


class LovaszCache(NamedTuple):
    sign: np.ndarray         # (N, C) sign(fg - probs); 0 on ignored rows
    gamma: np.ndarray        # (N, C) Lovász gradient in original order; 0 on ignored rows / unused classes
    n_classes_used: int      # |class set| (0: loss 0, gradient 0)


class LovaszGrads(NamedTuple):
    dprobs: np.ndarray


def lovasz_grad_sorted(fg_sorted: np.ndarray) -> np.ndarray:
    """The Lovász gradient g (sorted order) of the Jaccard loss for indicators (M,).

    g[i] = J(top i+1) - J(top i) with J(top 0) = 0, computed with cumulative sums.
    """
    gts = fg_sorted.sum()
    intersection = gts - np.cumsum(fg_sorted)
    union = gts + np.cumsum(1.0 - fg_sorted)       # >= 1 everywhere, see module docstring
    jaccard = 1.0 - intersection / union
    g = jaccard.copy()
    g[1:] = jaccard[1:] - jaccard[:-1]
    return g


def descending_order(e: np.ndarray) -> np.ndarray:
    """``np.argsort(-e, kind="stable")`` for errors e >= 0 (M,): descending, ties by index.

    The sort is the Lovász loss's main cost (one per class over every voxel of
    the batch, M ~ 10^6). NumPy's stable sort of floats is a timsort, slow on
    the heavy-tailed errors of a confident model; its default sort of 64-bit
    integers is a vectorised quicksort, many times faster but not stable. For
    float32 errors both are had at once: a non-negative float32's bit pattern
    is ordered like the float, so the 64-bit key

        key[n] = (0xFFFFFFFF - bits(e[n])) << 32  |  n

    sorts ascending exactly as (-e[n], n) does, and every key is distinct, so
    any sort gives the one stable order. Float64 errors (the gradchecks) keep
    the plain stable argsort. ``tests/nn/test_lovasz.py`` checks both agree.
    """
    if e.dtype == np.float32 and e.size < 2 ** 32:
        bits = np.ascontiguousarray(e).view(np.uint32)
        key = (np.uint64(0xFFFFFFFF) - bits.astype(np.uint64)) << np.uint64(32)
        key |= np.arange(e.size, dtype=np.uint64)
        key.sort()
        return (key & np.uint64(0xFFFFFFFF)).astype(np.intp)
    return np.argsort(-e, kind="stable")


def lovasz_class_terms(probs: np.ndarray, labels: np.ndarray):
    """Per-class values and the pieces of the backward, for kept entries only.

    probs (M, C), labels (M,) (no ignored entries). Returns
    ``(errors (M, C), gamma (M, C), loss_per_class (C,), present (C,) bool)``.
    """
    m, n_classes = probs.shape
    errors = np.zeros_like(probs)
    gamma = np.zeros_like(probs)
    losses = np.zeros(n_classes, dtype=probs.dtype)
    present = np.zeros(n_classes, dtype=bool)
    for c in range(n_classes):
        fg = (labels == c).astype(probs.dtype)
        present[c] = fg.sum() > 0
        if m == 0:
            continue
        e = np.abs(fg - probs[:, c])
        order = descending_order(e)                # descending; equal errors keep index order
        g = lovasz_grad_sorted(fg[order])
        losses[c] = np.dot(e[order], g)
        errors[:, c] = e
        gamma[order, c] = g                        # scatter back to the original order
    return errors, gamma, losses, present


def lovasz_softmax_forward(probs: np.ndarray, labels: np.ndarray, classes: str = "present",
                           ignore_index: int | None = None):
    """Lovász-softmax loss (Eq. 19). probs (N, C) in [0, 1], labels (N,) int.

    Returns ``(loss, cache)``; ``loss`` is a scalar of the probs' dtype.
    """
    dims = check_array("probs", probs, ("N", "C"))
    check_in_range("probs", probs, 0.0, 1.0)
    check_labels("labels", labels, dims["C"], ignore_index, dims["N"])
    if classes not in ("present", "all"):
        raise ValueError(f"classes: expected 'present' or 'all', got {classes!r}")

    kept = np.ones(labels.shape, bool) if ignore_index is None else labels != ignore_index
    _, gamma_kept, losses, present = lovasz_class_terms(probs[kept], labels[kept])
    used = present if classes == "present" else np.ones_like(present)
    if not kept.any():
        used = np.zeros_like(present)              # nothing to score at all: loss 0
    n_used = int(used.sum())
    loss = losses[used].sum() / n_used if n_used else 0.0

    n_classes = dims["C"]
    fg = (labels[:, None] == np.arange(n_classes)[None, :]).astype(probs.dtype)
    sign = np.sign(fg - probs) * kept[:, None]
    gamma = np.zeros_like(probs)
    gamma[kept] = gamma_kept * used[None, :]       # unused classes get no gradient
    return probs.dtype.type(loss), LovaszCache(sign, gamma, n_used)


def lovasz_softmax_backward(dloss, cache: LovaszCache) -> LovaszGrads:
    """dprobs[n, c] = -dloss * sign(fg - p)[n, c] * gamma[n, c] / |class set|."""
    g = check_scalar_cotangent("dloss", dloss)
    sign, gamma, n_used = cache
    if n_used == 0:
        return LovaszGrads(np.zeros_like(gamma))
    return LovaszGrads(-(g / n_used) * sign * gamma)
