"""The one rule for a ``backend=`` name: "numba", "numpy" or "auto".

Every stage with Numba kernels also has their plain NumPy twins (DESIGN.md §3), and
its public functions take ``backend=`` to choose. "auto" chooses the Numba kernels
unless the JIT is disabled (``NUMBA_DISABLE_JIT=1``): a kernel is then a pure-Python
loop, and the vectorised NumPy twin is faster. A package maps the resolved name to its
own functions (``rwref.splat.backend.resolve_backend``, ``rwref.nn.backend.resolve_ops``,
the ray casting, voxelising and visibility kernels of ``rwref.data.synth``).
"""

from __future__ import annotations

__all__ = ["BACKEND_NAMES", "backend_name"]

BACKEND_NAMES = ("auto", "numba", "numpy")


def backend_name(name) -> str:
    """"numba" or "numpy" for a ``name`` in BACKEND_NAMES; ValueError for any other."""
    if not isinstance(name, str) or name not in BACKEND_NAMES:
        raise ValueError(f"backend: expected 'auto', 'numba' or 'numpy', got {name!r}")
    if name == "auto":
        import numba       # only here: resolving "numba" or "numpy" needs no Numba
        return "numpy" if numba.config.DISABLE_JIT else "numba"
    return name
