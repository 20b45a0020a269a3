import numpy as np
import pytest

from rwref.core.checks import check_array, check_finite, check_in_range, check_shape


def test_named_dims_bind_across_arrays():
    dims = check_shape("x", np.zeros((2, 3, 5)), ("B", "C", None))
    with pytest.raises(ValueError, match=r"W: axis 1 \(C\) has size 4, but C=3"):
        check_shape("W", np.zeros((7, 4)), ("C_out", "C"), dims)


def test_wrong_ndim_and_fixed_size():
    with pytest.raises(ValueError, match="expected 2 dims"):
        check_shape("K", np.zeros((3,)), (3, 3))
    with pytest.raises(ValueError, match="axis 0 has size 4, expected 3"):
        check_shape("K", np.zeros((4, 3)), (3, 3))


def test_finite_names_first_bad_index():
    a = np.zeros((2, 3))
    a[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"x: non-finite value nan at index \(1, 2\)"):
        check_finite("x", a)


def test_range_and_dtype():
    with pytest.raises(ValueError, match=r"opacities: value 1.5 at index \(1,\)"):
        check_in_range("opacities", np.array([0.2, 1.5]), 0.0, 1.0)
    with pytest.raises(TypeError, match="float32 or float64"):
        check_array("x", np.zeros(3, dtype=np.int64), (3,))
    with pytest.raises(TypeError, match="numpy array"):
        check_shape("x", [1, 2], (2,))
