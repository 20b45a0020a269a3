"""Infrastructure shared by every stage: nothing here is part of the paper's maths.

``backend``           the one rule for a ``backend=`` name ("numba", "numpy", "auto")
``spec``              the stages' spec interface: from_preset, to_meta, from_meta (checked)
``stage_checkpoint``  the one loader of the stages' checkpoints (stage tag, spec, shapes)
"""
