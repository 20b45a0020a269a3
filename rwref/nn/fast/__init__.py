"""Numba twins of ``rwref.nn`` ops that are hot in the training steps.

Each file here has the same functions, signatures and caches as its reference in
``rwref.nn`` and is tied to it by a parity test in ``tests/nn/fast/``:

    gelu.py          rwref.nn.activations.gelu_forward / gelu_backward
    layer_norm.py    rwref.nn.layer_norm.layer_norm_forward / layer_norm_backward (last axis)
    silu.py          rwref.nn.activations.silu_forward / silu_backward (= swish)
    group_norm.py    rwref.nn.group_norm.group_norm_forward / group_norm_backward
    cross_entropy.py rwref.nn.cross_entropy.cross_entropy_forward / cross_entropy_backward

``simd_rows.py`` holds the explicit 16-lane row dot, AXPY and float32 exp that these
kernels and the world model's attention kernel (``rwref.world.fast``) share;
``tests/nn/fast/test_simd_rows.py`` ties each to NumPy.

``rwref.nn.backend`` gathers each set into one ``Ops`` (NUMPY, NUMBA); the world model
and the scene tokenizer pick one with their ``kernel`` setting.
"""
