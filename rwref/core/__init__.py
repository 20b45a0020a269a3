"""Infrastructure shared by every stage: nothing here is part of the paper's maths.

``backend``  the one rule for a ``backend=`` name ("numba", "numpy", "auto")
"""
