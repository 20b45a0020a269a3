"""The Numba twins of the world model's references in ``rwref.world``.

Nothing here is needed to understand the maths: each kernel has the contract of a
NumPy reference one level up, and a parity test in ``tests/world/fast/`` ties the
two together.

    temporal_attention_numba.py  temporal_attention.py: the causal temporal attention
                                 (Eq. 18), temporal_attention_forward / _backward on
                                 heads apart (B, Hd, T, d), and packed_attention_forward
                                 / _backward, which read q, k, v in place from the qkv
                                 linear's output (B, T, P, 3 C): the layout the world
                                 model runs

``rwref.world.temporal_mha`` chooses between the twins with its ``kernel`` setting
("numba" or "numpy", ``KERNELS``), which the world model passes down from
``WorldModelSpec.kernel``. This ``__init__`` imports nothing.
"""
