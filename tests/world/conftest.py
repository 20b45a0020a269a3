"""Fixtures of the world-model tests: a smoke-sized float64 model and its inputs."""

import numba
import numpy as np
import pytest

from rwref.world.model import WorldModel, WorldModelSpec


@pytest.fixture
def one_thread():
    """Run numba kernels on one thread: these tests call them thousands of times on tiny
    arrays, where waking a second thread costs more than the work (and much more when
    the 2-core machine is busy)."""
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(old)


SMOKE = dict(G=2, K=5, D=3, B=1, T=4, H=4, W=4)


def smoke_model(rng, num_commands=0, num_scales=2, kernel="numba", dim=8, max_frames=4):
    cb = rng.standard_normal((SMOKE["G"], SMOKE["K"], SMOKE["D"]))
    spec = WorldModelSpec(dim=dim, heads=2, blocks_per_scale=1, num_scales=num_scales, ffn_mult=2,
                          max_frames=max_frames, num_commands=num_commands, kernel=kernel)
    return WorldModel(rng, cb, spec, dtype=np.float64)


def smoke_inputs(rng, B=1, T=4, H=4, W=4, num_commands=0):
    idx = rng.integers(0, SMOKE["K"], (B, T, SMOKE["G"], H, W))
    disp = rng.standard_normal((B, T, 2)) * 2.0
    cmd = rng.integers(0, num_commands, (B, T)) if num_commands else None
    return idx, disp, cmd


@pytest.fixture
def make_model():
    """Factory: make_model(rng, num_commands=0, num_scales=2, kernel="numba", dim=8)."""
    return smoke_model


@pytest.fixture
def make_inputs():
    """Factory: make_inputs(rng, B=1, T=4, H=4, W=4, num_commands=0) -> (idx, disp, cmd)."""
    return smoke_inputs
