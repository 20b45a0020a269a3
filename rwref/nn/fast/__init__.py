"""Numba twins of ``rwref.nn`` ops that are hot in the training steps.

Each file here has the same functions, signatures and caches as its reference in
``rwref.nn`` and is tied to it by a parity test in ``tests/nn/fast/``:

    gelu.py          rwref.nn.activations.gelu_forward / gelu_backward
    layer_norm.py    rwref.nn.layer_norm.layer_norm_forward / layer_norm_backward (last axis)

The world model picks between a reference and its twin with its ``kernel``
setting (``rwref.world.backend``).
"""
