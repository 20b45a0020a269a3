"""rwref.data.pmath: the C library's scalar functions, elementwise.

Two ties: each function equals Python's ``math`` function of the same name bitwise
(both call libm's scalar code, on every CPU), and its NumPy twin to a few ulp (bitwise
on AVX2 machines, where NumPy calls libm too; SVML on AVX-512 differs in the last bits).
"""

import math

import numpy as np
import pytest

from rwref.data import pmath

_UNARY = [("sin", math.sin, np.sin, (-50, 50)), ("cos", math.cos, np.cos, (-50, 50)),
          ("tan", math.tan, np.tan, (-1.5, 1.5)), ("arctan", math.atan, np.arctan, (-20, 20)),
          ("arcsin", math.asin, np.arcsin, (-1, 1)), ("exp", math.exp, np.exp, (-30, 30))]


def _ulps(a, b):
    """Distance in units in the last place between float64 arrays."""
    ia = np.asarray(a, np.float64).view(np.int64)
    ib = np.asarray(b, np.float64).view(np.int64)
    ia = np.where(ia < 0, np.iinfo(np.int64).min - ia, ia)   # sign-magnitude -> ordered
    ib = np.where(ib < 0, np.iinfo(np.int64).min - ib, ib)
    return np.abs(ia - ib)


@pytest.mark.parametrize("name,scalar,twin,span", _UNARY, ids=[u[0] for u in _UNARY])
def test_unary_is_libm_bitwise_and_near_numpy(name, scalar, twin, span):
    x = np.random.default_rng(3).uniform(*span, 5000)
    got = getattr(pmath, name)(x)
    assert got.dtype == np.float64 and got.shape == x.shape
    expected = np.array([scalar(float(v)) for v in x])
    assert np.array_equal(got, expected), f"{name}: differs from math.{scalar.__name__}"
    assert _ulps(got, twin(x)).max() <= 4


def test_arctan2_broadcasts_and_is_libm_bitwise():
    rng = np.random.default_rng(4)
    y, x = rng.normal(size=(300, 1)), rng.normal(size=(1, 7))
    got = pmath.arctan2(y, x)
    assert got.shape == (300, 7)
    expected = np.array([[math.atan2(float(a), float(b)) for b in x[0]] for a in y[:, 0]])
    assert np.array_equal(got, expected)
    assert _ulps(got, np.arctan2(y, x)).max() <= 4
    # the quadrants, exactly: atan2(0, -1) = pi, atan2(-0.0, -1) = -pi
    assert pmath.arctan2(0.0, -1.0) == math.pi and pmath.arctan2(-0.0, -1.0) == -math.pi


def test_hypot_matches_numpy_and_keeps_shapes():
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(40, 3)) * 1e3, rng.normal(size=(40, 3))
    assert _ulps(pmath.hypot(a, b), np.hypot(a, b)).max() <= 1
    assert pmath.hypot(3.0, 4.0) == 5.0                     # exact case
    assert pmath.hypot(1e300, 1e300) == pytest.approx(math.sqrt(2) * 1e300)   # no overflow


def test_scalars_and_empty_arrays_keep_numpy_conventions():
    s = pmath.cos(0.0)
    assert isinstance(s, np.float64) and s == 1.0
    assert pmath.sin(np.zeros((0, 3))).shape == (0, 3)
    assert pmath.sin(np.arange(6.0).reshape(2, 3)).shape == (2, 3)
    assert np.isnan(pmath.arcsin(2.0))                      # outside the domain, as np.arcsin
    assert pmath.exp(800.0) == np.inf and np.isnan(pmath.exp(np.nan))


def test_wrap_angle_lands_in_minus_pi_pi():
    a = np.array([0.0, 3 * np.pi, -3 * np.pi + 0.1, 7.0, -7.0])
    w = pmath.wrap_angle(a)
    assert np.all(w <= np.pi) and np.all(w > -np.pi)
    assert np.allclose(np.cos(w), np.cos(a)) and np.allclose(np.sin(w), np.sin(a))
    assert w[3] == pytest.approx(7.0 - 2 * np.pi)
