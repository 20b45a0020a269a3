"""rwref.nn.fast.silu against its reference twin rwref.nn.activations.silu_*."""

import numpy as np
import pytest

from rwref.nn import activations as reference
from rwref.nn.fast import silu as fast
from rwref.nn.gradcheck import assert_gradcheck


def test_float64_gradcheck_every_entry(rng):
    x = rng.standard_normal((4, 3, 5)) * 3.0
    assert_gradcheck(fast.silu_forward, fast.silu_backward, {"x": x}, rng=rng)


@pytest.mark.parametrize("dtype, atol", [(np.float64, 1e-15), (np.float32, 1e-6)])
def test_parity_with_the_reference(rng, dtype, atol):
    # 5003 values: several parallel chunks and a ragged one, both signs, large |x|
    x = (rng.standard_normal(5003) * 6.0).astype(dtype)
    x[:4] = [-1000.0, 1000.0, 0.0, -0.0]
    dy = rng.standard_normal(x.shape).astype(dtype)
    y_ref, c_ref = reference.silu_forward(x)
    y, c = fast.silu_forward(x)
    np.testing.assert_allclose(y, y_ref, rtol=4 * np.finfo(dtype).eps, atol=atol)
    np.testing.assert_allclose(c.s, c_ref.s, rtol=4 * np.finfo(dtype).eps, atol=atol)
    np.testing.assert_allclose(fast.silu_backward(dy, c).dx, reference.silu_backward(dy, c_ref).dx,
                               rtol=8 * np.finfo(dtype).eps, atol=atol)
    assert np.isfinite(y).all() and y.dtype == dtype


def test_hand_computed_values():
    # silu(0) = 0, s(0) = 1/2, silu'(0) = 1/2; silu(2) = 2 / (1 + e^-2)
    y, c = fast.silu_forward(np.array([0.0, 2.0, -2.0]))
    np.testing.assert_allclose(y, [0.0, 2.0 / (1.0 + np.exp(-2.0)), -2.0 / (1.0 + np.exp(2.0))],
                               rtol=1e-15)
    np.testing.assert_allclose(fast.silu_backward(np.ones(3), c).dx[0], 0.5)


def test_bad_input(rng):
    x = rng.standard_normal(6).astype(np.float32)
    bad = x.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="x"):
        fast.silu_forward(bad)
    with pytest.raises(TypeError, match="float32 or float64"):
        fast.silu_forward(np.ones(3, np.float16))
    _, c = fast.silu_forward(x)
    with pytest.raises(ValueError, match="dy"):
        fast.silu_backward(np.ones(5, np.float32), c)
