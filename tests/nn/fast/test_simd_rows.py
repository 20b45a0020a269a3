"""The short-row SIMD helpers against their one-line NumPy twins."""

import numba
import numpy as np
import pytest

from rwref.nn.fast.simd_rows import count_finite, exp32_inplace, row_axpy, row_dot


@numba.njit
def _dot(x, xo, y, yo, d):
    return row_dot(x, xo, y, yo, d)


@numba.njit
def _axpy(alpha, x, xo, y, yo, d):
    row_axpy(alpha, x, xo, y, yo, d)


LENGTHS = [1, 3, 7, 8, 9, 15, 16, 17, 24, 31, 32, 40, 48]


@pytest.mark.parametrize("dtype,tol", [(np.float32, 2e-6), (np.float64, 1e-14)])
@pytest.mark.parametrize("d", LENGTHS)
def test_row_dot_and_axpy_equal_numpy(rng, dtype, tol, d):
    # every path: 16-lane chunks, the 8-lane chunk, the scalar tail, odd offsets
    x = rng.standard_normal(64).astype(dtype)
    y = rng.standard_normal(70).astype(dtype)
    xo, yo = 5, 11
    got = _dot(x, xo, y, yo, d)
    want = float(x[xo:xo + d].astype(np.float64) @ y[yo:yo + d].astype(np.float64))
    assert abs(got - want) <= tol * np.sqrt(d) * (1 + abs(want))
    alpha = dtype(-0.37)
    y_numba, y_numpy = y.copy(), y.copy()
    _axpy(alpha, x, xo, y_numba, yo, d)
    y_numpy[yo:yo + d] += alpha * x[xo:xo + d]
    np.testing.assert_allclose(y_numba, y_numpy, rtol=tol, atol=tol)
    # nothing outside the row is touched
    np.testing.assert_array_equal(y_numba[:yo], y[:yo])
    np.testing.assert_array_equal(y_numba[yo + d:], y[yo + d:])


def test_exp32_within_one_ulp_of_exp():
    x = np.linspace(-87.0, 87.9, 400_001).astype(np.float32)
    got = x.copy()
    exp32_inplace(got, 0, got.size, np.empty(got.size, np.int32))
    want = np.exp(x.astype(np.float64))
    ulps = np.abs(got - want) / want / np.finfo(np.float32).eps
    assert ulps.max() < 1.0
    assert got.dtype == np.float32


def test_exp32_exact_points_clamps_and_offsets():
    x = np.array([7.0, 0.0, -1.0, 1.0, -200.0, 200.0, 7.0], np.float32)
    exp32_inplace(x, 1, 5, np.empty(5, np.int32))
    assert x[0] == 7.0 and x[6] == 7.0                 # outside [start, start + count)
    assert x[1] == 1.0                                  # exp(0) = 1 exactly
    np.testing.assert_allclose(x[2:4], [np.exp(-1.0), np.e], rtol=2e-7)
    np.testing.assert_allclose(x[4], np.exp(np.float64(-87.33654)), rtol=1e-5)   # lower clamp
    np.testing.assert_allclose(x[5], np.exp(np.float64(88.0)), rtol=1e-6)              # upper clamp


def test_count_finite():
    x = np.arange(10, dtype=np.float32)
    x[[2, 5, 7]] = [np.nan, np.inf, -np.inf]
    assert count_finite(x, 0, 10) == 7
    assert count_finite(x, 3, 2) == 2                  # x[3], x[4]
    assert count_finite(x.astype(np.float64), 0, 10) == 7
    big = np.array([np.finfo(np.float32).max, -np.finfo(np.float32).max], np.float32)
    assert count_finite(big, 0, 2) == 2
