"""dst[idx] += src for one camera's candidates (``camera_scatter``): the Numba twin
against the NumPy line, by hand, and bad input."""

import numpy as np
import pytest

from rwref.splat.camera_scatter import add_rows_numba, add_rows_numpy


def test_by_hand():
    for add in (add_rows_numpy, add_rows_numba):
        dst = np.ones((5, 2))
        add(dst, np.array([1, 3]), np.array([[1.0, 2.0], [3.0, 4.0]]))
        np.testing.assert_array_equal(dst, [[1, 1], [2, 3], [1, 1], [4, 5], [1, 1]])
        vec = np.zeros(4)
        add(vec, np.array([0, 2]), np.array([0.5, -1.0]))
        np.testing.assert_array_equal(vec, [0.5, 0, -1.0, 0])


@pytest.mark.parametrize("parallel", [None, False, True])
@pytest.mark.parametrize("shape", [(), (3,), (18,)])
def test_numba_twin_equals_numpy_bitwise(shape, parallel):
    rng = np.random.default_rng(0)
    n = 20000                      # ~6000 rows: three parallel chunks, the last one partial
    idx = np.flatnonzero(rng.random(n) < 0.3)
    src = rng.standard_normal((idx.size,) + shape).astype(np.float32)   # added into float64
    a = rng.standard_normal((n,) + shape)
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
