"""The two VQ-VAE loss terms around a quantiser (van den Oord et al. 2017), Eq. 15-16.

z_e is the encoder output (the latents s_Air / s_N-Air of Eq. 8) and ``codes``
the code vectors the quantiser picked for each of them (s'_Air / s'_N-Air of
Eq. 9, already gathered from the codebook). sg[.] is the stop-gradient:
treated as a constant in the backward.

    codebook loss    L_cb  = || sg[z_e] - codes ||^2 / (M D)   moves the codes to the latents
    commitment loss  L_com = || z_e - sg[codes] ||^2 / (M D)   keeps the latents near their codes

The paper's Eq. 15 writes L_Com = ||s - s'||^2 without stop-gradients; we read
it as the usual pair, with L_VAE = L_Recon + L_cb + beta L_com (the codebook
term is needed because the codebooks are trained without EMA, DESIGN.md §5).

Shapes: z_e (..., D) and codes (..., D), the same shape; M = prod(...) is the
number of quantised vectors and D the code dimension.

Reduction: the mean over all M * D entries (as PyTorch's ``F.mse_loss``, which
the common VQ-VAE code uses), not a sum over D and a mean over M. The two
differ by the factor D; with ours, beta keeps its usual meaning (0.25 ... 1).

Backward (x = z_e - codes):

    codebook:    dcodes = dloss * (-2 x) / (M D),   and nothing reaches z_e
    commitment:  dz_e   = dloss * ( 2 x) / (M D),   and nothing reaches codes

The stop-gradient side is absent from the grads on purpose (not a zero array):
it is not the mathematical derivative (the value does depend on it), so a
gradcheck checks only the field that is there, and the spec test checks that
the other one is missing. The quantiser (argmin, the straight-through copy of
the decoder's gradient onto z_e, the scatter of dcodes onto codebook rows) is
a separate op. Both losses are smooth (no non-differentiable points).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from .cross_entropy import check_scalar_cotangent

__all__ = ["codebook_loss_forward", "codebook_loss_backward", "CodebookLossGrads",
           "commitment_loss_forward", "commitment_loss_backward", "CommitmentLossGrads",
           "VQLossCache"]


class VQLossCache(NamedTuple):
    x: np.ndarray          # z_e - codes
    count: int             # M * D


class CodebookLossGrads(NamedTuple):
    dcodes: np.ndarray


class CommitmentLossGrads(NamedTuple):
    dz_e: np.ndarray


def _difference(z_e, codes):
    if not isinstance(z_e, np.ndarray) or z_e.ndim < 1:
        raise ValueError(f"z_e: expected shape (..., D), got {getattr(z_e, 'shape', type(z_e).__name__)}")
    spec = tuple(f"m{i}" for i in range(z_e.ndim - 1)) + ("D",)
    dims = check_array("z_e", z_e, spec)
    check_array("codes", codes, spec, dims)
    return VQLossCache(z_e - codes, max(z_e.size, 1))


def codebook_loss_forward(z_e: np.ndarray, codes: np.ndarray):
    """L_cb = mean over entries of (sg[z_e] - codes)^2. z_e, codes (..., D)."""
    cache = _difference(z_e, codes)
    return z_e.dtype.type(np.sum(cache.x ** 2) / cache.count), cache


def codebook_loss_backward(dloss, cache: VQLossCache) -> CodebookLossGrads:
    """dcodes = dloss * 2 (codes - z_e) / (M D); z_e gets nothing (stop-gradient)."""
    g = check_scalar_cotangent("dloss", dloss)
    return CodebookLossGrads((-2.0 * g / cache.count) * cache.x)


def commitment_loss_forward(z_e: np.ndarray, codes: np.ndarray):
    """L_com = mean over entries of (z_e - sg[codes])^2. z_e, codes (..., D)."""
    cache = _difference(z_e, codes)
    return z_e.dtype.type(np.sum(cache.x ** 2) / cache.count), cache


def commitment_loss_backward(dloss, cache: VQLossCache) -> CommitmentLossGrads:
    """dz_e = dloss * 2 (z_e - codes) / (M D); codes get nothing (stop-gradient)."""
    g = check_scalar_cotangent("dloss", dloss)
    return CommitmentLossGrads((2.0 * g / cache.count) * cache.x)
