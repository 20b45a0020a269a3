"""exp(-s) with plain + and * (``fast/exp_neg.py``) and its Numba twin: bitwise alike,
accurate, and in float32 computed in float32 (the compositors' G, Eq. 4-5)."""

import numpy as np
import pytest

from rwref.splat.fast.exp_neg import exp_neg
from rwref.splat.fast.exp_neg_numba import exp_neg_numba


@pytest.mark.parametrize("dtype, max_ulp", [(np.float64, 1.0), (np.float32, 1.25)])
def test_exp_neg_twins_are_bitwise_equal_and_accurate(dtype, max_ulp):
    """Both twins compute exp(-s) in the dtype itself, bit for bit alike, and within
    max_ulp of the exact value (np.exp in float64, then measured in the dtype's ulps)."""
    rng = np.random.default_rng(5)
    s = np.concatenate([rng.uniform(0, 6, 20000), [0.0, 6.0, np.log(2.0), 5.5425, 1e-300],
                        np.arange(10) * np.log(2.0)]).astype(dtype)   # k steps in 2^-k
    ref = exp_neg(s, dtype)
    assert ref.dtype == dtype
    np.testing.assert_array_equal(exp_neg_numba(s), ref)
    exact = np.exp(-s.astype(np.float64))
    ulps = np.abs(ref - exact) / np.spacing(exact.astype(dtype)).astype(np.float64)
    assert ulps.max() <= max_ulp


def test_exp_neg_float32_is_computed_in_float32():
    """Not float64 rounded to float32: for about a tenth of the inputs the float32
    polynomial's last bit differs from the correctly rounded value (a float64 exp
    rounded down would agree everywhere)."""
    s = np.linspace(0.0, 6.0, 10001).astype(np.float32)
    got = exp_neg(s, np.float32)
    rounded = np.exp(-s.astype(np.float64)).astype(np.float32)
    assert 0.02 < np.mean(got != rounded) < 0.3


def test_exp_neg_rejects_other_dtypes():
    with pytest.raises(TypeError, match="float32 or float64"):
        exp_neg(np.zeros(3), np.float16)
