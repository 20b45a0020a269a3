"""The Numba kernels of the world model (``temporal_attention_numba.py``: Eq. 18)."""
