"""rwref.nn.fast.gelu against its reference twin rwref.nn.activations.gelu_*."""

import numpy as np
import pytest
from scipy.special import log_ndtr

from rwref.nn import activations as reference
from rwref.nn.fast import gelu as fast
from rwref.nn.gradcheck import assert_gradcheck


def test_float64_gradcheck_every_entry(rng):
    x = rng.standard_normal((3, 4, 5)) * 2.0
    assert_gradcheck(fast.gelu_forward, fast.gelu_backward, {"x": x}, rng=rng)


def test_float64_matches_the_reference_to_rounding(rng):
    x = rng.standard_normal((64, 33)) * 3.0
    dy = rng.standard_normal(x.shape)
    y_ref, c_ref = reference.gelu_forward(x)
    y, c = fast.gelu_forward(x)
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-15)
    np.testing.assert_allclose(c.cdf, c_ref.cdf, rtol=0, atol=1e-15)
    np.testing.assert_allclose(fast.gelu_backward(dy, c).dx, reference.gelu_backward(dy, c_ref).dx,
                               rtol=0, atol=1e-14)


def test_float32_phi_is_within_a_few_ulp_of_the_exact_cdf():
    # Phi(x) exactly, from log Phi in float64; the erfc-form polynomial must stay within
    # 3e-7 everywhere (about 5 float32 ulp at Phi ~ 1), across the branch at x = 0,
    # the far tails (Phi -> 0 and 1) and sizes that are not a multiple of the chunk.
    x = np.linspace(-30.0, 30.0, 300_007).astype(np.float32)
    y, c = fast.gelu_forward(x)
    exact = np.exp(log_ndtr(x.astype(np.float64)))
    assert np.abs(c.cdf - exact).max() <= 3e-7
    assert np.abs(y - x.astype(np.float64) * exact).max() <= 3e-7 * 30.0
    assert c.cdf[x < -14].max() < 1e-40 + 1e-37 and c.cdf[x > 6].min() >= np.float32(1.0) - 1e-7
    assert y.dtype == np.float32 and c.cdf.dtype == np.float32


def test_float32_parity_with_the_reference(rng):
    x = (rng.standard_normal((257, 129)) * 2.5).astype(np.float32)
    dy = rng.standard_normal(x.shape).astype(np.float32)
    y_ref, c_ref = reference.gelu_forward(x)
    y, c = fast.gelu_forward(x)
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=6e-7)
    np.testing.assert_allclose(fast.gelu_backward(dy, c).dx, reference.gelu_backward(dy, c_ref).dx,
                               rtol=0, atol=2e-6)


def test_a_wrong_gelu_would_fail(rng):
    # The tanh approximation differs from the erf form by up to ~5e-4: far outside the
    # parity tolerance above, so a kernel that used it could not pass these tests.
    x = np.linspace(-4, 4, 2001).astype(np.float32)
    tanh_form = 0.5 * x * (1 + np.tanh(np.sqrt(2 / np.pi) * (x + 0.044715 * x ** 3)))
    assert np.abs(fast.gelu_forward(x)[0] - tanh_form).max() > 1e-4


def test_non_contiguous_input_and_bad_input(rng):
    x = rng.standard_normal((6, 8)).astype(np.float32)
    y, _ = fast.gelu_forward(x[:, ::2])
    np.testing.assert_allclose(y, reference.gelu_forward(x[:, ::2])[0], atol=6e-7)
    bad = x.copy()
    bad[2, 3] = np.nan
    with pytest.raises(ValueError, match="x"):
        fast.gelu_forward(bad)
    with pytest.raises(TypeError, match="float32 or float64"):
        fast.gelu_forward(np.ones(3, np.float16))
    _, c = fast.gelu_forward(x)
    with pytest.raises(ValueError, match="dy"):
        fast.gelu_backward(np.ones((6, 7), np.float32), c)
