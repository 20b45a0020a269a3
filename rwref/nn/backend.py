"""The hot element-wise and normalisation ops of ``rwref.nn`` as one ``Ops`` per backend.

``NUMPY`` holds the reference functions a reader studies (``activations.py``,
``layer_norm.py``, ``group_norm.py``, ``cross_entropy.py``); ``NUMBA`` their fused twins
in ``rwref/nn/fast/``, with the same signatures and cache types, each tied to its
reference by a parity test (``tests/nn/fast/``). A model that takes ``kernel=`` (the
world model, the scene tokenizer) resolves it here once and calls ``ops.<name>``, so
its forward and backward read the same for both.

:func:`resolve_ops` accepts "numpy", "numba" or "auto" (``rwref.core.backend``: Numba
unless the JIT is disabled).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

from ..core.backend import backend_name
from . import activations, cross_entropy, group_norm, layer_norm
from .fast import cross_entropy as fast_cross_entropy
from .fast import gelu as fast_gelu
from .fast import group_norm as fast_group_norm
from .fast import layer_norm as fast_layer_norm
from .fast import silu as fast_silu

__all__ = ["Ops", "NUMPY", "NUMBA", "resolve_ops"]


class Ops(NamedTuple):
    name: str                          # "numpy" | "numba"
    gelu_forward: Callable
    gelu_backward: Callable
    silu_forward: Callable
    silu_backward: Callable
    layer_norm_forward: Callable       # the Numba twin normalises the last axis only
    layer_norm_backward: Callable
    group_norm_forward: Callable
    group_norm_backward: Callable
    cross_entropy_forward: Callable
    cross_entropy_backward: Callable


NUMPY = Ops("numpy", activations.gelu_forward, activations.gelu_backward,
            activations.silu_forward, activations.silu_backward,
            layer_norm.layer_norm_forward, layer_norm.layer_norm_backward,
            group_norm.group_norm_forward, group_norm.group_norm_backward,
            cross_entropy.cross_entropy_forward, cross_entropy.cross_entropy_backward)

NUMBA = Ops("numba", fast_gelu.gelu_forward, fast_gelu.gelu_backward,
            fast_silu.silu_forward, fast_silu.silu_backward,
            fast_layer_norm.layer_norm_forward, fast_layer_norm.layer_norm_backward,
            fast_group_norm.group_norm_forward, fast_group_norm.group_norm_backward,
            fast_cross_entropy.cross_entropy_forward, fast_cross_entropy.cross_entropy_backward)


def resolve_ops(kernel) -> Ops:
    """An Ops, or the Ops of a name ("numpy", "numba", "auto")."""
    if isinstance(kernel, Ops):
        return kernel
    return {"numpy": NUMPY, "numba": NUMBA}[backend_name(kernel)]
