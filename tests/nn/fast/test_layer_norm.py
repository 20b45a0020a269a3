"""rwref.nn.fast.layer_norm against its reference twin rwref.nn.layer_norm."""

import numpy as np
import pytest

from rwref.nn import layer_norm as reference
from rwref.nn.fast import layer_norm as fast
from rwref.nn.gradcheck import assert_gradcheck


def _inputs(rng, shape, dtype=np.float64):
    x = (rng.standard_normal(shape) * 2.0 + 0.5).astype(dtype)
    gamma = (1.0 + 0.3 * rng.standard_normal(shape[-1])).astype(dtype)
    beta = (0.2 * rng.standard_normal(shape[-1])).astype(dtype)
    return x, gamma, beta


def test_float64_gradcheck_every_entry(rng):
    x, gamma, beta = _inputs(rng, (3, 2, 6))

    def backward(dy, cache):
        g = fast.layer_norm_backward(dy, cache)
        return {"dx": g.dx, "dgamma": g.dgamma, "dbeta": g.dbeta}
    assert_gradcheck(lambda x, gamma, beta: fast.layer_norm_forward(x, gamma, beta), backward,
                     {"x": x, "gamma": gamma, "beta": beta}, rng=rng)


@pytest.mark.parametrize("dtype, atol", [(np.float64, 1e-12), (np.float32, 2e-5)])
def test_parity_with_the_reference_over_many_chunks(rng, dtype, atol):
    # 301 rows: several parallel chunks of 64 rows and a ragged last one
    x, gamma, beta = _inputs(rng, (7, 43, 40), dtype)
    dy = rng.standard_normal(x.shape).astype(dtype)
    y_ref, c_ref = reference.layer_norm_forward(x, gamma, beta)
    y, c = fast.layer_norm_forward(x, gamma, beta)
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=atol)
    np.testing.assert_allclose(c.xhat, c_ref.xhat, rtol=0, atol=atol)
    np.testing.assert_allclose(c.rstd, c_ref.rstd, rtol=10 * atol, atol=0)
    assert c.axes == c_ref.axes and c.rstd.shape == c_ref.rstd.shape
    g_ref, g = reference.layer_norm_backward(dy, c_ref), fast.layer_norm_backward(dy, c)
    np.testing.assert_allclose(g.dx, g_ref.dx, rtol=0, atol=atol)
    # sums over 301 rows: compare relative to their size
    for name in ("dgamma", "dbeta"):
        a, b = getattr(g, name), getattr(g_ref, name)
        assert np.abs(a - b).max() <= 50 * atol * np.abs(b).max(), name


def test_hand_computed_row():
    # x = (1, 2, 3, 4): mean 2.5, var 1.25, xhat = (x - 2.5) / sqrt(1.25 + eps)
    x = np.array([[1.0, 2.0, 3.0, 4.0]])
    y, c = fast.layer_norm_forward(x, np.full(4, 2.0), np.full(4, 1.0), eps=1e-5)
    expected = 2.0 * (x - 2.5) / np.sqrt(1.25 + 1e-5) + 1.0
    np.testing.assert_allclose(y, expected, rtol=1e-14)
    # a uniform dy is removed by the mean subtraction: dx = 0; dbeta = dy, dgamma = dy xhat
    g = fast.layer_norm_backward(np.ones((1, 4)), c)
    np.testing.assert_allclose(g.dx, 0.0, atol=1e-14)
    np.testing.assert_allclose(g.dbeta, 1.0)
    np.testing.assert_allclose(g.dgamma, c.xhat[0], rtol=1e-14)


def test_bad_input(rng):
    x, gamma, beta = _inputs(rng, (4, 5))
    with pytest.raises(ValueError, match="gamma"):
        fast.layer_norm_forward(x, gamma[:4], beta)
    with pytest.raises(ValueError, match="last axis"):
        fast.layer_norm_forward(x, gamma, beta, axes=(0,))
    with pytest.raises(TypeError, match="dtype"):
        fast.layer_norm_forward(x.astype(np.float32), gamma, beta)
    bad = x.copy()
    bad[1, 2] = np.inf
    with pytest.raises(ValueError, match="x: non-finite"):
        fast.layer_norm_forward(bad, gamma, beta)
    _, c = fast.layer_norm_forward(x, gamma, beta)
    with pytest.raises(ValueError, match="dy"):
        fast.layer_norm_backward(np.ones((4, 6)), c)
