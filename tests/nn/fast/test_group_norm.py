"""rwref.nn.fast.group_norm against its reference twin rwref.nn.group_norm."""

import numpy as np
import pytest

from rwref.nn import group_norm as reference
from rwref.nn.fast import group_norm as fast
from rwref.nn.gradcheck import assert_gradcheck


def _inputs(rng, shape, dtype=np.float64):
    x = (rng.standard_normal(shape) * 2.0 + 0.7).astype(dtype)
    C = shape[1]
    gamma = (1.0 + 0.3 * rng.standard_normal(C)).astype(dtype)
    beta = (0.2 * rng.standard_normal(C)).astype(dtype)
    return x, gamma, beta


def test_float64_gradcheck_every_entry(rng):
    x, gamma, beta = _inputs(rng, (2, 4, 3, 2))

    def backward(dy, cache):
        g = fast.group_norm_backward(dy, cache)
        return {"dx": g.dx, "dgamma": g.dgamma, "dbeta": g.dbeta}
    assert_gradcheck(lambda x, gamma, beta: fast.group_norm_forward(x, gamma, beta, 2), backward,
                     {"x": x, "gamma": gamma, "beta": beta}, rng=rng)


@pytest.mark.parametrize("dtype, atol", [(np.float64, 1e-12), (np.float32, 3e-5)])
@pytest.mark.parametrize("shape, groups", [((2, 8, 9, 7), 4), ((1, 6, 5, 4, 3), 3), ((3, 4), 2)])
def test_parity_with_the_reference(rng, dtype, atol, shape, groups):
    x, gamma, beta = _inputs(rng, shape, dtype)
    dy = rng.standard_normal(shape).astype(dtype)
    y_ref, c_ref = reference.group_norm_forward(x, gamma, beta, groups)
    y, c = fast.group_norm_forward(x, gamma, beta, groups)
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=atol)
    np.testing.assert_allclose(c.xhat, c_ref.xhat, rtol=0, atol=atol)
    np.testing.assert_allclose(c.rstd, c_ref.rstd, rtol=atol)
    np.testing.assert_allclose(c.mean, c_ref.mean, rtol=0, atol=atol)
    g_ref, g = reference.group_norm_backward(dy, c_ref), fast.group_norm_backward(dy, c)
    np.testing.assert_allclose(g.dx, g_ref.dx, rtol=0, atol=atol)
    for name in ("dgamma", "dbeta"):
        a, b = getattr(g, name), getattr(g_ref, name)
        assert a.dtype == dtype and np.abs(a - b).max() <= 20 * atol * max(1.0, np.abs(b).max()), name


def test_groups_are_independent_and_hand_computed():
    # two groups of one channel each: each normalised on its own entries
    x = np.array([[[1.0, 3.0], [10.0, 30.0]]])            # (B=1, C=2, S=2)
    y, c = fast.group_norm_forward(x, np.ones(2), np.zeros(2), groups=2, eps=1e-12)
    np.testing.assert_allclose(y, [[[-1.0, 1.0], [-1.0, 1.0]]], rtol=1e-9)
    np.testing.assert_allclose(c.mean, [[2.0, 20.0]])
    # one group over both channels: the mean is 11 for all four entries
    _, c1 = fast.group_norm_forward(x, np.ones(2), np.zeros(2), groups=1)
    np.testing.assert_allclose(c1.mean, [[11.0]])


def test_bad_input(rng):
    x, gamma, beta = _inputs(rng, (2, 6, 4))
    with pytest.raises(ValueError, match="not divisible"):
        fast.group_norm_forward(x, gamma, beta, 4)
    with pytest.raises(TypeError, match="dtype"):
        fast.group_norm_forward(x.astype(np.float32), gamma, beta, 2)
    bad = x.copy()
    bad[1, 2, 3] = np.nan
    with pytest.raises(ValueError, match="x: non-finite"):
        fast.group_norm_forward(bad, gamma, beta, 2)
    _, c = fast.group_norm_forward(x, gamma, beta, 2)
    with pytest.raises(ValueError, match="dy"):
        fast.group_norm_backward(np.ones((2, 6, 5)), c)
