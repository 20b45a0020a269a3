"""a[idx] and dst[idx] += src for one camera's candidates (``camera_scatter``): the Numba
twins against the NumPy lines, by hand, and bad input."""

import numpy as np
import pytest

from rwref.splat.fast.camera_scatter import (add_rows_numba, add_rows_numpy, take_rows_numba,
                                            take_rows_numpy)


def test_by_hand():
    for add in (add_rows_numpy, add_rows_numba):
        dst = np.ones((5, 2))
        add(dst, np.array([1, 3]), np.array([[1.0, 2.0], [3.0, 4.0]]))
        np.testing.assert_array_equal(dst, [[1, 1], [2, 3], [1, 1], [4, 5], [1, 1]])
        vec = np.zeros(4)
        add(vec, np.array([0, 2]), np.array([0.5, -1.0]))
        np.testing.assert_array_equal(vec, [0.5, 0, -1.0, 0])


def _camera_rows(seed, shape):
    """A scene of 20000 rows of the given trailing shape and a camera's ~6000 of them:
    three parallel chunks, the last one partial."""
    rng = np.random.default_rng(seed)
    n = 20000
    idx = np.flatnonzero(rng.random(n) < 0.3)
    return rng, idx, rng.standard_normal((n,) + shape)


@pytest.mark.parametrize("parallel", [None, False, True])
@pytest.mark.parametrize("shape", [(), (3,), (18,)])
def test_numba_twin_equals_numpy_bitwise(shape, parallel):
    rng, idx, a = _camera_rows(0, shape)
    src = rng.standard_normal((idx.size,) + shape).astype(np.float32)   # added into float64
    b = a.copy()
    add_rows_numpy(a, idx, src)
    add_rows_numba(b, idx, src, parallel=parallel)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[idx], b[idx] * 0)      # something was added


def test_bad_input_is_refused():
    dst = np.zeros((4, 2))
    for add in (add_rows_numpy, add_rows_numba):
        with pytest.raises(ValueError, match="strictly increasing"):
            add(dst, np.array([2, 2]), np.zeros((2, 2)))
        with pytest.raises(ValueError, match=r"rows must lie in \[0, 4\)"):
            add(dst, np.array([1, 4]), np.zeros((2, 2)))
        with pytest.raises(ValueError, match="src: expected shape"):
            add(dst, np.array([1, 2]), np.zeros((2, 3)))
        with pytest.raises(ValueError, match="1-D integer"):
            add(dst, np.array([1.0]), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="C-contiguous"):
        add_rows_numba(np.zeros((2, 4))[:, ::2], np.array([0]), np.zeros((1, 2)))


def test_take_by_hand():
    a = np.arange(10.0).reshape(5, 2)
    for take in (take_rows_numpy, take_rows_numba):
        for parallel in ((None, False, True) if take is take_rows_numba else (None,)):
            kw = {} if parallel is None else {"parallel": parallel}
            got = take(a, np.array([3, 0, 3]), **kw)        # any order, repeats allowed
            np.testing.assert_array_equal(got, [[6, 7], [0, 1], [6, 7]])
            np.testing.assert_array_equal(take(np.arange(4.0), np.array([2]), **kw), [2.0])


@pytest.mark.parametrize("parallel", [None, False, True])
@pytest.mark.parametrize("shape", [(), (3,), (18,)])
def test_take_twin_equals_numpy(shape, parallel):
    _, idx, a = _camera_rows(1, shape)
    a = a.astype(np.float32)
    want = take_rows_numpy(a, idx)
    got = take_rows_numba(a, idx, parallel=parallel)
    assert got.shape == want.shape and got.dtype == np.float32 and got.flags.c_contiguous
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(take_rows_numba(a.T.copy().T, idx, parallel=parallel), want)


def test_take_bad_input_is_refused():
    a = np.zeros((4, 2))
    for take in (take_rows_numpy, take_rows_numba):
        with pytest.raises(ValueError, match=r"rows must lie in \[0, 4\)"):
            take(a, np.array([1, 4]))
        with pytest.raises(ValueError, match=r"rows must lie in \[0, 4\)"):
            take(a, np.array([-1]))
        with pytest.raises(ValueError, match="1-D integer"):
            take(a, np.array([[1]]))
