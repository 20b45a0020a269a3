"""render()'s Backend: one per implementation, and the one resolver of backend= values."""

import numba
import numpy as np
import pytest

from rwref.bench.splat import ring_rig
from rwref.splat import composite, projection
from rwref.splat.backend import BACKENDS, NUMBA, NUMPY, Backend, resolve_backend
from rwref.splat.fast import composite_numba, projection_numba
from rwref.splat.render import render, render_backward


def test_each_backend_runs_its_own_twins():
    assert NUMPY.project_backward is projection.project_backward
    assert NUMPY.composite_backward is composite.composite_backward
    assert NUMBA.project_backward is projection_numba.project_backward_numba
    assert NUMBA.composite_backward is composite_numba.composite_backward
    assert BACKENDS == {"numpy": NUMPY, "numba": NUMBA}
    assert all(b.name == name for name, b in BACKENDS.items())


def test_resolve_backend():
    assert resolve_backend("numpy") is NUMPY and resolve_backend("numba") is NUMBA
    assert resolve_backend("auto") is (NUMPY if numba.config.DISABLE_JIT else NUMBA)
    custom = NUMPY._replace(name="mine")
    assert resolve_backend(custom) is custom
    with pytest.raises(ValueError, match="backend"):
        resolve_backend("cuda")


def test_render_takes_auto_and_a_backend_and_records_it():
    rng = np.random.default_rng(1)
    n = 40
    means = np.stack([rng.uniform(2, 8, n), rng.uniform(-2, 2, n), rng.uniform(-1, 1, n)], 1)
    g = (means, rng.standard_normal((n, 4)), rng.uniform(0.1, 0.5, (n, 3)),
         rng.uniform(0.1, 0.9, n), rng.uniform(0, 1, (n, 3)))
    viewmats, Ks = ring_rig(32, 24)
    bg = np.zeros(3)
    outs = {}
    for backend in ("numpy", NUMPY, "auto"):
        out, cache = render(*g, viewmats[:1], Ks[:1], 32, 24, bg, backend=backend)
        assert isinstance(cache.backend, Backend)
        assert cache.backend is resolve_backend(backend)
        render_backward(*[np.ones_like(x) for x in out], cache)
        outs[cache.backend.name] = out
    for a, b in zip(outs["numpy"], outs[resolve_backend("auto").name]):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
