"""rwref: a NumPy/Numba reference implementation of RenderWorld.

Every differentiable op is a ``forward``/``backward`` pair with an explicit cache
(see ``docs/conventions.md``). Equation numbers ("Eq. N") follow ``docs/equations.md``.
"""

__version__ = "0.1.0"
