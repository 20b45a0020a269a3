"""The reconstruction loss of one head: cross-entropy + lambda1 Lovász-softmax (Eq. 14, 19).

Eq. 14 writes L_Recon as the log-likelihood of a categorical decoder, i.e. the
softmax cross-entropy; the paper's stage-1 loss (Eq. 19) adds lambda1 times the
Lovász-softmax, which we add for every head against its own target (DESIGN.md §5):

    p      = softmax(logits) over classes                       logits (N, C), target (N,)
    L_rec  = CE(logits, target) + lambda1 Lovasz(p, target)     both means ("present" classes)

Backward: dlogits = dCE + softmax_backward(lambda1 dLovasz/dp). The Lovász term is
piecewise linear in p; its non-differentiable points (ties in the error sort
between a foreground and a background entry, and errors of exactly 0) are listed in
``rwref.nn.lovasz``. ``lovasz_margin`` measures how far an input is from them.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..nn.backend import resolve_ops
from ..core.checks import check_array
from ..nn.cross_entropy import check_labels
from ..nn.lovasz import lovasz_softmax_backward, lovasz_softmax_forward
from ..nn.softmax import SoftmaxCache, softmax_backward

__all__ = ["recon_loss_forward", "recon_loss_backward", "ReconLossCache", "ReconLossGrads",
           "lovasz_margin"]


class ReconLossCache(NamedTuple):
    ce: tuple
    softmax: tuple | None
    lovasz: tuple | None
    lam: float
    present: np.ndarray | None   # the class columns the Lovász term scored
    kernel: str                  # the cross-entropy's implementation ("numba" / "numpy")


class ReconLossGrads(NamedTuple):
    dlogits: np.ndarray


def recon_loss_forward(logits: np.ndarray, target: np.ndarray, lam: float,
                       kernel: str = "numba"):
    """logits (N, C), target (N,) int -> ((loss, ce, lovasz), cache); loss = ce + lam lovasz.

    ``kernel``: the cross-entropy's implementation (``rwref.nn.backend``)."""
    check_array("logits", logits, ("N", "C"))
    check_labels("target", target, logits.shape[1], n=logits.shape[0])
    ce, c_ce = resolve_ops(kernel).cross_entropy_forward(logits, target)
    if lam == 0:
        return (float(ce), float(ce), 0.0), ReconLossCache(c_ce, None, None, 0.0, None, kernel)
    # The cross-entropy has computed p = softmax(logits) already: the Lovász term uses it,
    # and the softmax backward needs nothing else.
    p = c_ce.p
    c_sm = SoftmaxCache(p, 1)
    # Only the classes present in the target enter the "present" Lovász mean, and an
    # absent class gets no gradient, so scoring the present columns alone gives the
    # same loss and gradient with fewer sorts (a batch rarely holds all 18 classes).
    present = np.flatnonzero(np.bincount(target, minlength=logits.shape[1]))
    remap = np.zeros(logits.shape[1], np.int64)
    remap[present] = np.arange(present.size)
    # Float32 softmax can exceed 1 by one ulp; the Lovász op checks probs in [0, 1].
    p_present = np.clip(p[:, present], 0.0, 1.0)
    lov, c_lov = lovasz_softmax_forward(p_present, remap[target])
    cache = ReconLossCache(c_ce, c_sm, c_lov, lam, present, kernel)
    return (float(ce) + lam * float(lov), float(ce), float(lov)), cache


def recon_loss_backward(dloss: float, cache: ReconLossCache) -> ReconLossGrads:
    """dlogits = dloss (dCE/dlogits + lam softmax^T dLovasz/dp)."""
    dlogits = resolve_ops(cache.kernel).cross_entropy_backward(dloss, cache.ce).dlogits
    if cache.lovasz is not None:
        dp = np.zeros_like(dlogits)
        dp[:, cache.present] = lovasz_softmax_backward(cache.lam * dloss, cache.lovasz).dprobs
        dlogits = dlogits + softmax_backward(dp, cache.softmax).dx
    return ReconLossGrads(dlogits)


def lovasz_margin(logits: np.ndarray, target: np.ndarray) -> float:
    """Distance of an input from the Lovász term's kinks (for gradcheck set-ups).

    The smallest |e_fg - e_bg| over pairs of a foreground and a background entry of
    the same class that are neighbours in the sorted error order, and the smallest
    error itself. A finite-difference step far below this margin never crosses a kink.
    """
    z = logits - logits.max(axis=1, keepdims=True)
    p = np.exp(z) / np.exp(z).sum(axis=1, keepdims=True)
    margin = np.inf
    for c in range(p.shape[1]):
        fg = target == c
        if not fg.any():
            continue
        e = np.abs(fg - p[:, c])
        order = np.argsort(-e, kind="stable")
        es, fs = e[order], fg[order]
        mixed = fs[1:] != fs[:-1]
        if mixed.any():
            margin = min(margin, float(np.min(np.abs(np.diff(es))[mixed])))
        margin = min(margin, float(e.min()))
    return margin
