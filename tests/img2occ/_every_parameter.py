"""The end-to-end gradcheck of an Img2Occ model on every entry of every parameter, shared by
test_model.py (the monocular model) and test_stereo_model.py (the stereo head in play)."""

import numpy as np

from _margins import forward_margins
from rwref.img2occ.objective import Img2OccObjective
from rwref.nn.gradcheck import gradcheck_module


def gradcheck_every_parameter(model, inputs, targets, inspect=None):
    """Eq. 6-7 and every auxiliary term at non-trivial weights, float64, one thread (tiny
    images: threads only add overhead). First asserts that the toy scene is far (relative to
    the 1e-5 step) from every discontinuity the loss can see and that every term is in play;
    ``inspect(values, maps, cache)`` may assert more on the forward. Returns the report."""
    import numba
    m = forward_margins(model, inputs, targets)
    assert m["pairs"] > 5000
    assert min(m["skip"], m["clamp"], m["stop"], m["live"]) > 1e-3, m
    assert m["radius"] > 1e-3, m
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        obj = Img2OccObjective(model, class_weights=np.linspace(0.5, 2.0, 18), depth_weight=0.8,
                               depth_net_weight=0.6, metric_depth_weight=0.4,
                               termination_weight=0.7, sem2d_weight=0.5,
                               free_space_weight=0.9)
        values, _, maps, cache = obj.run(inputs, targets)
        assert min(values.dn, values.md, values.term, values.s2d, values.fs) > 0   # all in play
        err = np.abs(maps.depth - targets.depth)[targets.mask] / targets.depth[targets.mask]
        assert err.min() > 1e-3                            # away from L_md's kink
        if inspect is not None:
            inspect(values, maps, cache)
        rep = gradcheck_module(obj, {"inputs": inputs, "targets": targets}, wrt_inputs=[],
                               tol="model")
    finally:
        numba.set_num_threads(old)
    assert rep.passed, str(rep)
    assert {r.name for r in rep.inputs} == set(model.params)
    # every parameter really gets a gradient (no dead branch)
    for r in rep.inputs:
        assert abs(r.analytic) > 0 or r.max_abs == 0, r.name
    return rep
