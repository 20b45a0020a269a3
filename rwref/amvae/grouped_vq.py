"""Grouped vector quantisation of a latent map with its two loss terms (Eq. 9, 15, 16).

A latent map s (B, G D, h, w) holds G groups of D channels per cell (channel g D + d).
Group g is quantised in its own codebook C_g (K_g, D); several groups may share one
codebook (the plain VQ-VAE: every group uses the same one). Per group, with
v = s's group-g vectors (M = B h w rows of D):

    k*(n)   = argmin_k || v_n - C_g[k] ||^2                  (Eq. 9, ``quantizer.py``)
    q_n     = C_g[k*(n)]                                      what the decoder sees
    L_cb_g  = mean (sg[v] - q)^2,   L_com_g = mean (v - sg[q])^2      (Eq. 15, ``rwref.nn.vq_losses``)
    L_vq    = sum_g (L_cb_g + beta L_com_g)                   (the beta term of Eq. 16)

Each group's terms are means over its M D entries and the groups add up, so every
variant (one pass with G groups, or two passes with G/2 each) weighs its codes alike.

Backward, for the decoder's dq (B, G D, h, w) and the loss cotangent dL:

    ds     = dq  (straight-through, a definition: ``quantizer.quantize_backward``)
             + beta dL dcom/dv                                (commitment, to the encoder)
    dC_g   = scatter-add over rows n with k*(n) = k of dL dcb/dq_n   (codebook term only)

Straight-through surrogate for gradchecks. The STE is not the derivative of the
forward (argmin is piecewise constant), so a finite difference cannot check it as is.
``frozen`` (a :class:`FrozenVQ` taken from a base forward) replaces the quantiser by

    q = v + sg[q0 - v0],   k* = k*_0,   L_cb = mean(sg[v0] - C_g[k*_0])^2,   L_com = mean(v - sg[q0])^2

whose *exact* derivative is the STE backward above and whose value at the base point
equals the real forward. Non-differentiable points of the real forward: argmin ties
(broken towards the lower index).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.checks import check_array
from ..nn.embedding import embedding_backward, embedding_forward
from ..nn.vq_losses import (codebook_loss_backward, codebook_loss_forward,
                                commitment_loss_backward, commitment_loss_forward)

from .quantizer import QuantizeCache, quantize_backward, quantize_forward

__all__ = ["grouped_vq_forward", "grouped_vq_backward", "GroupedVQCache", "GroupedVQGrads",
           "FrozenVQ", "frozen_from_cache", "split_groups", "merge_groups"]


def split_groups(s: np.ndarray, groups: int) -> np.ndarray:
    """(B, G D, h, w) -> (B, G, h, w, D) (a copy), channel g D + d -> [:, g, ..., d]."""
    B, GD, h, w = s.shape
    if GD % groups:
        raise ValueError(f"s: {GD} latent channels are not divisible into G={groups} groups")
    return np.ascontiguousarray(s.reshape(B, groups, GD // groups, h, w).transpose(0, 1, 3, 4, 2))


def merge_groups(v: np.ndarray) -> np.ndarray:
    """(B, G, h, w, D) -> (B, G D, h, w), the inverse of :func:`split_groups`."""
    B, G, h, w, D = v.shape
    return np.ascontiguousarray(v.transpose(0, 1, 4, 2, 3).reshape(B, G * D, h, w))


class FrozenVQ(NamedTuple):
    """Base-point quantities held fixed by the straight-through surrogate."""
    indices: np.ndarray    # (B, G, h, w) k*_0
    v: np.ndarray          # (B, G, h, w, D) v0, the encoder vectors
    q: np.ndarray          # (B, G, h, w, D) q0 = C[k*_0]


class GroupedVQCache(NamedTuple):
    indices: np.ndarray    # (B, G, h, w) int64
    v: np.ndarray          # (B, G, h, w, D)
    q: np.ndarray          # (B, G, h, w, D)
    assignment: tuple      # codebook name per group
    shapes: dict           # codebook name -> (K, D)
    beta: float
    cb_caches: list        # per group: (embedding cache, codebook-loss cache, commitment cache)
    terms: np.ndarray      # (G, 2) per group (L_cb, L_com)


class GroupedVQGrads(NamedTuple):
    ds: np.ndarray         # (B, G D, h, w)
    dcodebooks: dict       # name -> (K, D)


def grouped_vq_forward(s: np.ndarray, codebooks: dict, assignment: tuple, beta: float,
                       frozen: FrozenVQ | None = None):
    """Quantise s (B, G D, h, w); group g uses ``codebooks[assignment[g]]`` (K, D).

    Returns ``((q (B, G D, h, w), indices (B, G, h, w), L_vq), cache)``.
    """
    G = len(assignment)
    check_array("s", s, (None, None, None, None))
    v = split_groups(s, G)
    B, _, h, w, D = v.shape
    for name in set(assignment):
        if name not in codebooks:
            raise KeyError(f"grouped_vq: no codebook named {name!r} (have {sorted(codebooks)})")
        check_array(f"codebook {name}", codebooks[name], (None, D))
    if frozen is not None:
        check_array("frozen.v", frozen.v, v.shape)
        if frozen.indices.shape != v.shape[:4]:
            raise ValueError(f"frozen.indices: shape {frozen.indices.shape}, expected {v.shape[:4]}")
    indices = np.zeros((B, G, h, w), np.int64)
    q = np.zeros_like(v)
    caches, terms = [], np.zeros((G, 2))
    for g, name in enumerate(assignment):
        cb = codebooks[name]
        vg = v[:, g].reshape(-1, D)
        if frozen is None:
            (qg, idx), _ = quantize_forward(vg, cb)
            q_dec = qg                                       # what the decoder sees: C[k*]
            v_for_cb, q_for_com = vg, qg
        else:
            idx = frozen.indices[:, g].reshape(-1)
            v0, q0 = frozen.v[:, g].reshape(-1, D), frozen.q[:, g].reshape(-1, D)
            q_dec = vg + (q0 - v0)                           # value C[k*_0], d/dv = identity
            v_for_cb, q_for_com = v0, q0
        codes, c_emb = embedding_forward(idx, cb)            # live C[k*]: carries dC
        l_cb, c_cb = codebook_loss_forward(v_for_cb, codes)
        l_com, c_com = commitment_loss_forward(vg, q_for_com)
        indices[:, g] = idx.reshape(B, h, w)
        q[:, g] = q_dec.reshape(B, h, w, D)
        caches.append((c_emb, c_cb, c_com))
        terms[g] = (l_cb, l_com)
    loss = float(terms[:, 0].sum() + beta * terms[:, 1].sum())
    shapes = {name: codebooks[name].shape for name in set(assignment)}
    cache = GroupedVQCache(indices, v, q, tuple(assignment), shapes, beta, caches, terms)
    return (merge_groups(q), indices, loss), cache


def grouped_vq_backward(dq: np.ndarray, dloss: float, cache: GroupedVQCache) -> GroupedVQGrads:
    """ds = dq (straight-through) + beta dL dL_com/dv; dC from the codebook terms only."""
    v = cache.v
    B, G, h, w, D = v.shape
    check_array("dq", dq, (B, G * D, h, w), finite=False)
    dv = split_groups(dq, G)
    dcodebooks = {name: np.zeros(shape, dtype=v.dtype) for name, shape in cache.shapes.items()}
    for g, name in enumerate(cache.assignment):
        c_emb, c_cb, c_com = cache.cb_caches[g]
        # The straight-through copy of the decoder's gradient onto the encoder output.
        dv[:, g] = quantize_backward(dv[:, g].reshape(-1, D),
                                     QuantizeCache(c_emb.indices, cache.shapes[name][0])
                                     ).dz.reshape(B, h, w, D)
        dv[:, g] += commitment_loss_backward(cache.beta * dloss, c_com).dz_e.reshape(B, h, w, D)
        dcodes = codebook_loss_backward(dloss, c_cb).dcodes          # (M, D)
        dcodebooks[name] += embedding_backward(dcodes, c_emb).dtable
    return GroupedVQGrads(merge_groups(dv), dcodebooks)


def frozen_from_cache(cache: GroupedVQCache) -> FrozenVQ:
    """The surrogate's base point from a real forward's cache (copies)."""
    return FrozenVQ(cache.indices.copy(), cache.v.copy(), cache.q.copy())
