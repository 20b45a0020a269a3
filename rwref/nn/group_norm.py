"""Group normalisation (Wu & He 2018) with a per-channel affine map.

x has shape (B, C, *spatial) (spatial may be empty, (H, W) or (X, Y, Z)...).
The C channels are split into G consecutive groups of C/G channels; channel c
is in group g = c // (C/G). For every sample b and group g the statistics run
over the group's M = (C/G) * prod(spatial) entries:

    mu    = mean(x over the group)
    var   = mean((x - mu)^2)                (biased, as in PyTorch)
    r     = 1 / sqrt(var + eps)             ("rstd")
    xhat  = (x - mu) r
    y     = gamma[c] xhat + beta[c]

Backward (derivation in docs/derivations/normalisation.md), with g = dy gamma[c]
and means over the group's M entries:

    dbeta[c]  = sum_{b, spatial} dy
    dgamma[c] = sum_{b, spatial} dy xhat
    dx        = r (g - mean(g) - xhat mean(g xhat))

Shapes: x (B, C, *spatial), gamma (C,), beta (C,) -> y like x. C % G must be
0. Smooth everywhere (eps > 0 keeps r finite for a constant group).
Used with swish in the OccWorld-style VQ-VAE encoder/decoder (DESIGN.md §5).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from .module import Module

__all__ = ["group_norm_forward", "group_norm_backward", "GroupNormCache", "GroupNormGrads",
           "GroupNorm", "check_groups", "check_group_norm_inputs"]


class GroupNormCache(NamedTuple):
    xhat: np.ndarray       # (B, C, *spatial) normalised input
    rstd: np.ndarray       # (B, G) 1 / sqrt(var + eps)
    mean: np.ndarray       # (B, G) group means (kept for cross-checkers)
    gamma: np.ndarray      # (C,)
    groups: int


class GroupNormGrads(NamedTuple):
    dx: np.ndarray
    dgamma: np.ndarray
    dbeta: np.ndarray


def check_groups(channels: int, groups) -> None:
    """C channels must split into G equal groups."""
    if not isinstance(groups, (int, np.integer)) or isinstance(groups, bool) or groups < 1:
        raise ValueError(f"group_norm: groups must be a positive int, got {groups!r}")
    if channels % groups != 0:
        raise ValueError(f"group_norm: C={channels} channels are not divisible by G={groups} "
                         f"groups (C must be a multiple of G)")


def _grouped(a: np.ndarray, groups: int) -> np.ndarray:
    """(B, C, *spatial) -> (B, G, M) view: one row of M entries per (sample, group).

    Channels of one group are consecutive, so a C-order reshape puts each
    group's C/G channels (with all their spatial entries) in one row.
    """
    return a.reshape(a.shape[0], groups, -1)


def check_group_norm_inputs(x, gamma, beta, groups, eps) -> None:
    """The entry checks of GroupNorm (shared with its Numba twin)."""
    if not isinstance(x, np.ndarray) or x.ndim < 2:
        raise ValueError(f"x: expected shape (B, C, *spatial), got "
                         f"{getattr(x, 'shape', type(x).__name__)}")
    dims = check_array("x", x, ("B", "C") + (None,) * (x.ndim - 2))
    check_array("gamma", gamma, ("C",), dims)
    check_array("beta", beta, ("C",), dims)
    check_groups(dims["C"], groups)
    if not eps > 0:
        raise ValueError(f"group_norm: eps must be > 0, got {eps}")


def group_norm_forward(x: np.ndarray, gamma: np.ndarray, beta: np.ndarray, groups: int,
                       eps: float = 1e-5):
    """GroupNorm. x (B, C, *spatial), gamma (C,), beta (C,), G = groups -> y like x."""
    check_group_norm_inputs(x, gamma, beta, groups, eps)
    xg = _grouped(x, groups)                         # (B, G, M)
    if xg.shape[-1] == 0:
        raise ValueError(f"x: group_norm needs a non-empty spatial extent, got shape {x.shape}")
    mean = xg.mean(axis=-1)                          # (B, G)
    centred = xg - mean[..., None]
    var = np.mean(centred * centred, axis=-1)        # biased variance
    rstd = 1.0 / np.sqrt(var + eps)
    xhat = (centred * rstd[..., None]).reshape(x.shape)
    # Broadcast the per-channel affine over (B, C, *spatial).
    affine_shape = (1, -1) + (1,) * (x.ndim - 2)
    y = xhat * gamma.reshape(affine_shape) + beta.reshape(affine_shape)
    return y, GroupNormCache(xhat, rstd, mean, gamma, groups)


def group_norm_backward(dy: np.ndarray, cache: GroupNormCache) -> GroupNormGrads:
    """dx = r (g - mean(g) - xhat mean(g xhat)) per group, g = dy gamma; dgamma, dbeta sums."""
    xhat, rstd, _, gamma, groups = cache
    check_array("dy", dy, xhat.shape, finite=False)
    reduce_axes = (0,) + tuple(range(2, dy.ndim))    # everything except C
    dbeta = dy.sum(axis=reduce_axes)
    dgamma = (dy * xhat).sum(axis=reduce_axes)
    affine_shape = (1, -1) + (1,) * (dy.ndim - 2)
    g = _grouped(dy * gamma.reshape(affine_shape), groups)   # dL/dxhat, (B, G, M)
    xh = _grouped(xhat, groups)
    mean_g = g.mean(axis=-1, keepdims=True)
    mean_gx = (g * xh).mean(axis=-1, keepdims=True)
    dx = rstd[..., None] * (g - mean_g - xh * mean_gx)
    return GroupNormGrads(dx.reshape(dy.shape), dgamma, dbeta)


class GroupNorm(Module):
    """params: gamma (C,) = 1, beta (C,) = 0 (the identity affine at init).

    No random initialisation, so no ``rng`` argument.
    """

    def __init__(self, groups: int, channels: int, eps: float = 1e-5, dtype=np.float32,
                 ops=None):
        """``ops``: an ``rwref.nn.backend.Ops`` whose group-norm pair to call (None: the
        functions of this file, the same as ``backend.NUMPY``)."""
        super().__init__()
        self.ops = ops
        check_groups(channels, groups)
        self.groups, self.eps = groups, eps
        self.params["gamma"] = np.ones(channels, dtype)
        self.params["beta"] = np.zeros(channels, dtype)

    def forward(self, x):
        forward = group_norm_forward if self.ops is None else self.ops.group_norm_forward
        return forward(x, self.params["gamma"], self.params["beta"], self.groups, self.eps)

    def backward(self, dy, cache):
        g = (group_norm_backward if self.ops is None else self.ops.group_norm_backward)(dy, cache)
        return {"dx": g.dx}, {"gamma": g.dgamma, "beta": g.dbeta}
