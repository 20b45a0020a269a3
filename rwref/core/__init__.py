"""Infrastructure shared by every stage: nothing here is part of the paper's maths.

``checks``            the entry checks every op runs (shape, dtype, finiteness, range)
``atomic``            whole files or none: write beside the target, then rename
``checkpoint``        ``.npz`` checkpoints without pickle (arrays plus one JSON meta)
``runtime``           process settings applied before NumPy loads (BLAS threads, allocator)
``backend``           the one rule for a ``backend=`` name ("numba", "numpy", "auto")
``spec``              the stages' spec interface: from_preset, to_meta, from_meta (checked)
``stage_checkpoint``  the one loader of the stages' checkpoints (stage tag, spec, shapes)
"""
