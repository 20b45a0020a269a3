"""The Img2Occ training objective: the model and a list of named, weighted loss terms.

    L = sum_k weight_k L_k        over the terms of ``objective_terms``, in this order

    name  weight               L_k                                            module
    eq7   1                    L_sem + depth_weight L_dep (Eq. 6-7)           losses.py
    dn    depth_net_weight     L_dn, the lifting's depth distribution         auxiliary_losses.py
    md    metric_depth_weight  L_md, the rendered depth's relative error      auxiliary_losses.py
    term  termination_weight   L_term, the spread of the ray termination      auxiliary_losses.py
    s2d   sem2d_weight         L_s2d, 2D semantics of the image features      rwref.nn.cross_entropy
    fs    free_space_weight    L_fs, the mean opacity of the seen voxels      auxiliary_losses.py
    nb    neighbour_weight     L_nb, Eq. 6-7 on the neighbour keyframes'      multiframe.py
                               cameras (only when ``neighbours`` are given),
                               + neighbour_metric_depth_weight L_md on them

A term of weight 0 is skipped: neither evaluated nor differentiated, and its
``LossValues`` field stays 0. Every auxiliary weight 0 (and no class weights) is the
paper's loss, Eq. 7, alone.

Forward: ``Img2Occ.forward`` (rendering the second moment D2 = sum_i w_i z_i^2 only if a
kept term asks for it), then each kept term's forward on the ``TermInputs``:
(L_k, the ``LossValues`` fields it reports, its NamedTuple cache). The total adds
weight_k L_k in the list order, in Python floats: L = ((w_0 L_0 + w_1 L_1) + w_2 L_2) + ...

Backward: dL_k = dL weight_k. A term's backward maps dL_k to cotangents of the model's
outputs, keyed by the ``Img2Occ.backward`` keyword they feed (dsemantic, ddepth,
ddepth_logits, dalpha, ddepth2, dsem2d, ddensity, dvoxels). The terms run in reverse
order; where several feed one cotangent (ddepth: eq7, md and term) their arrays are
added in the list order, ((eq7 + md) + term), so the sum is the same whatever order the
backwards ran in. Then ``Img2Occ.backward`` takes every cotangent to the parameters.
"""

from __future__ import annotations

from functools import partial
from typing import Callable, NamedTuple

import numpy as np

from ..nn.cross_entropy import (check_scalar_cotangent, cross_entropy_nd_backward,
                                cross_entropy_nd_forward)
from .auxiliary_losses import (depth_distribution_loss_backward, depth_distribution_loss_forward,
                               free_space_loss_backward, free_space_loss_forward,
                               metric_depth_loss_backward, metric_depth_loss_forward,
                               termination_loss_backward, termination_loss_forward)
from .inputs import Img2OccInputs, Img2OccTargets
from .losses import LossValues, img2occ_loss_backward, img2occ_loss_forward
from .model import Z2_SCALE, Img2Occ, RenderedMaps, VolumeOutputs
from .multiframe import Neighbours, neighbour_term_backward, neighbour_term_forward
from .voxel_head import NUM_SEM_CLASSES

__all__ = ["Img2OccObjective", "LossTerm", "TermInputs", "ObjectiveCache", "objective_terms"]


class TermInputs(NamedTuple):
    """What a term's forward reads: the model, the sample and the model's outputs."""
    model: Img2Occ
    inputs: Img2OccInputs
    targets: Img2OccTargets
    vout: VolumeOutputs
    maps: RenderedMaps
    neighbours: Neighbours | None


class LossTerm(NamedTuple):
    """One term of the objective.

    forward(TermInputs) -> (L_k, {LossValues field: value}, cache (a NamedTuple));
    backward(dL_k, cache) -> {Img2Occ.backward keyword: cotangent}."""
    name: str
    weight: float               # its factor in L; 0 skips it
    forward: Callable
    backward: Callable
    depth2: bool = False        # needs the rendered second moment (Img2Occ.forward(depth2=True))
    neighbours: bool = False    # evaluated only when neighbour keyframes are given


class ObjectiveCache(NamedTuple):
    model: tuple                # Img2Occ.forward's cache
    terms: tuple                # (LossTerm, its cache) of every evaluated term, in list order

    def term(self, name: str):
        """The cache of the evaluated term ``name``."""
        for term, cache in self.terms:
            if term.name == name:
                return cache
        raise KeyError(f"term {name!r} was not evaluated (weight 0, or no neighbours given); "
                       f"evaluated: {[t.name for t, _ in self.terms]}")


# ---------------------------------------------------------------- the terms' forwards and backwards
def _eq7_forward(t: TermInputs, class_weights, depth_weight):
    values, cache = img2occ_loss_forward(t.maps.semantic, t.maps.depth, t.targets.labels,
                                         t.targets.depth, t.targets.mask, class_weights,
                                         depth_weight)
    return values.total, {"sem": values.sem, "dep": values.dep}, cache


def _eq7_backward(g, cache):
    dsem, ddep = img2occ_loss_backward(g, cache)
    return {"dsemantic": dsem, "ddepth": ddep}


def _depth_net_forward(t: TermInputs):
    loss, cache = depth_distribution_loss_forward(t.vout.depth_logits, t.targets.depth_fm,
                                                  t.model.spec.bins)
    return float(loss), {"dn": float(loss)}, cache


def _depth_net_backward(g, cache):
    return {"ddepth_logits": depth_distribution_loss_backward(g, cache)}


def _metric_depth_forward(t: TermInputs):
    loss, cache = metric_depth_loss_forward(t.maps.depth, t.targets.depth, t.targets.mask)
    return float(loss), {"md": float(loss)}, cache


def _metric_depth_backward(g, cache):
    return {"ddepth": metric_depth_loss_backward(g, cache)}


def _termination_forward(t: TermInputs):
    # the rendered channel is (z / Z2_SCALE)^2 (values ~1); the loss takes sum_i w_i z_i^2
    loss, cache = termination_loss_forward(t.maps.depth, t.maps.depth2 * Z2_SCALE ** 2,
                                           t.maps.alpha, t.targets.depth, t.targets.mask)
    return float(loss), {"term": float(loss)}, cache


def _termination_backward(g, cache):
    dd, dd2, dalpha = termination_loss_backward(g, cache)
    return {"ddepth": dd, "ddepth2": dd2 * Z2_SCALE ** 2, "dalpha": dalpha}


def _sem2d_forward(t: TermInputs, class_weights):
    # the 2D head has the 17 semantic classes (no free): their weights
    w = None if class_weights is None else np.asarray(class_weights)[:NUM_SEM_CLASSES]
    loss, cache = cross_entropy_nd_forward(t.vout.sem2d_logits, t.targets.sem_fm, 255, w)
    return float(loss), {"s2d": float(loss)}, cache


def _sem2d_backward(g, cache):
    return {"dsem2d": cross_entropy_nd_backward(g, cache).dlogits}


def _free_space_forward(t: TermInputs):
    loss, cache = free_space_loss_forward(t.vout.density_logit, t.vout.count > 0)
    return float(loss), {"fs": float(loss)}, cache


def _free_space_backward(g, cache):
    return {"ddensity": free_space_loss_backward(g, cache)}


def _neighbour_forward(t: TermInputs, class_weights, depth_weight, backend, metric_depth_weight):
    values, cache = neighbour_term_forward(t.model, t.vout, t.inputs.geometry.centres,
                                           t.neighbours, class_weights, depth_weight, backend,
                                           metric_depth_weight)
    return values.total, {"nb": values.total}, cache


def _neighbour_backward(model, g, cache):
    return {"dvoxels": neighbour_term_backward(model, g, cache)}


def objective_terms(model: Img2Occ, class_weights=None, depth_weight: float = 1.0,
                    depth_net_weight: float = 0.0, metric_depth_weight: float = 0.0,
                    termination_weight: float = 0.0, sem2d_weight: float = 0.0,
                    free_space_weight: float = 0.0, neighbour_weight: float = 1.0,
                    backend: str = "numba", neighbour_metric_depth_weight: float = 0.0) -> tuple:
    """The objective's terms in the order they are added (module docstring), weight-0
    terms included. ``class_weights`` (18,) or None weigh L_sem, L_s2d and L_nb's L_sem."""
    return (
        LossTerm("eq7", 1.0, partial(_eq7_forward, class_weights=class_weights,
                                     depth_weight=depth_weight), _eq7_backward),
        LossTerm("dn", float(depth_net_weight), _depth_net_forward, _depth_net_backward),
        LossTerm("md", float(metric_depth_weight), _metric_depth_forward,
                 _metric_depth_backward),
        LossTerm("term", float(termination_weight), _termination_forward,
                 _termination_backward, depth2=True),
        LossTerm("s2d", float(sem2d_weight), partial(_sem2d_forward, class_weights=class_weights),
                 _sem2d_backward),
        LossTerm("fs", float(free_space_weight), _free_space_forward, _free_space_backward),
        LossTerm("nb", float(neighbour_weight),
                 partial(_neighbour_forward, class_weights=class_weights,
                         depth_weight=depth_weight, backend=backend,
                         metric_depth_weight=float(neighbour_metric_depth_weight)),
                 partial(_neighbour_backward, model), neighbours=True),
    )


def _add_in_list_order(parts: list):
    """The contributions to one cotangent, collected in reverse term order, summed in
    the terms' list order (the first term's array first)."""
    parts = parts[::-1]
    if len(parts) > 1 and not all(isinstance(p, np.ndarray) for p in parts):
        raise TypeError("only array cotangents can be fed by several terms")
    total = parts[0]
    for p in parts[1:]:
        total = total + p
    return total


class Img2OccObjective:
    """The model and its loss as one module (for the gradcheck and the trainer).

    L = L_sem + depth_weight L_dep (Eq. 7) + depth_net_weight L_dn
        + metric_depth_weight L_md + termination_weight L_term + sem2d_weight L_s2d
        + free_space_weight L_fs + neighbour_weight L_nb
    (L_nb includes neighbour_metric_depth_weight L_md on the neighbour cameras)
    as the list ``self.terms`` (``objective_terms``; module docstring). All auxiliary
    weights 0 = the paper's loss alone; L_nb counts only when ``neighbours`` are given.
    forward(inputs, targets, neighbours=None) -> (L, cache); backward(dL, cache) -> ({}, grads).
    ``params`` is the model's own dict (no copy).
    """

    def __init__(self, model: Img2Occ, class_weights=None, depth_weight: float = 1.0,
                 depth_net_weight: float = 0.0, metric_depth_weight: float = 0.0,
                 termination_weight: float = 0.0, sem2d_weight: float = 0.0,
                 backend: str = "numba", free_space_weight: float = 0.0,
                 neighbour_weight: float = 1.0, neighbour_metric_depth_weight: float = 0.0):
        self.model = model
        self.params = model.params
        self.backend = backend
        self.terms = objective_terms(model, class_weights, depth_weight, depth_net_weight,
                                     metric_depth_weight, termination_weight, sem2d_weight,
                                     free_space_weight, neighbour_weight, backend,
                                     neighbour_metric_depth_weight)

    def run(self, inputs, targets, neighbours=None):
        """-> (LossValues, VolumeOutputs, RenderedMaps, ObjectiveCache). ``neighbours``: a
        ``multiframe.Neighbours`` (or None: L_nb is skipped)."""
        kept = [t for t in self.terms
                if t.weight and (neighbours is not None or not t.neighbours)]
        (vout, maps), fcache = self.model.forward(inputs, self.backend,
                                                  depth2=any(t.depth2 for t in kept))
        ins = TermInputs(self.model, inputs, targets, vout, maps, neighbours)
        total, fields, caches = None, {}, []
        for term in kept:
            loss, reported, cache = term.forward(ins)
            total = term.weight * loss if total is None else total + term.weight * loss
            fields.update(reported)
            caches.append((term, cache))
        values = LossValues(total=total, **fields)
        return values, vout, maps, ObjectiveCache(fcache, tuple(caches))

    def forward(self, inputs, targets, neighbours=None):
        values, _, _, cache = self.run(inputs, targets, neighbours)
        return np.float64(values.total), cache

    def backward(self, dloss, cache: ObjectiveCache):
        g = check_scalar_cotangent("dloss", dloss)
        parts = {}
        for term, tcache in reversed(cache.terms):
            for key, value in term.backward(g * term.weight, tcache).items():
                parts.setdefault(key, []).append(value)
        cotangents = {key: _add_in_list_order(p) for key, p in parts.items()}
        return {}, self.model.backward(cache=cache.model, **cotangents)
