"""Which implementation of the world model's hot ops a module calls: "numba" or "numpy".

Every world-model module takes ``kernel`` ("numba", the default, or "numpy") and picks
its ops here. "numpy" is the reference a reader studies (``rwref.nn``); "numba" are
the fast twins, tied to the reference by parity tests. Both give the same cache
types, so a model's forward and backward read the same either way.

    op                    numpy (reference)                  numba (fast twin)
    GELU                  rwref.nn.activations               rwref.nn.fast.gelu
    LayerNorm (last axis) rwref.nn.layer_norm                rwref.nn.fast.layer_norm
    cross-entropy (Eq.20) rwref.nn.cross_entropy             rwref.nn.fast.cross_entropy
    causal attention      rwref.nn.attention (causal=True)   rwref.world.temporal_attention
                          (split heads, sequences)           (packed: reads qkv in place)
"""

from __future__ import annotations

from types import SimpleNamespace

from rwref.nn import activations, cross_entropy
from rwref.nn.fast import cross_entropy as fast_cross_entropy
from rwref.nn.fast import gelu as fast_gelu
from rwref.nn.fast import layer_norm as fast_layer_norm

__all__ = ["KERNEL_NAMES", "check_kernel", "gelu_ops", "layer_norm_ops", "cross_entropy_ops"]

KERNEL_NAMES = ("numba", "numpy")

_GELU = {"numba": SimpleNamespace(forward=fast_gelu.gelu_forward, backward=fast_gelu.gelu_backward),
         "numpy": SimpleNamespace(forward=activations.gelu_forward,
                                  backward=activations.gelu_backward)}

_LAYER_NORM = {"numba": SimpleNamespace(forward=fast_layer_norm.layer_norm_forward,
                                        backward=fast_layer_norm.layer_norm_backward),
               "numpy": None}       # None: rwref.nn.layer_norm.LayerNorm's own functions

_CROSS_ENTROPY = {
    "numba": SimpleNamespace(forward=fast_cross_entropy.cross_entropy_forward,
                             backward=fast_cross_entropy.cross_entropy_backward),
    "numpy": SimpleNamespace(forward=cross_entropy.cross_entropy_forward,
                             backward=cross_entropy.cross_entropy_backward)}


def check_kernel(kernel: str) -> str:
    if kernel not in KERNEL_NAMES:
        raise ValueError(f"world model: kernel must be one of {KERNEL_NAMES}, got {kernel!r}")
    return kernel


def gelu_ops(kernel: str):
    """The GELU pair for ``kernel``: ``.forward(x) -> (y, GeluCache)``, ``.backward(dy, cache)``."""
    return _GELU[check_kernel(kernel)]


def layer_norm_ops(kernel: str):
    """The ``ops`` argument of ``rwref.nn.layer_norm.LayerNorm`` for ``kernel``."""
    return _LAYER_NORM[check_kernel(kernel)]


def cross_entropy_ops(kernel: str):
    """The cross-entropy pair for ``kernel`` (same signatures and cache either way)."""
    return _CROSS_ENTROPY[check_kernel(kernel)]
