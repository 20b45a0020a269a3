"""The compositor's sigma cut and pixel box: the parallel Numba twin against NumPy."""

import numpy as np
import pytest

from rwref.splat.fast.pixel_box import cut_and_box, cut_and_box_numba


def _conics_and_opacities(rng, n):
    a = rng.uniform(0.01, 2.0, n)
    c = rng.uniform(0.01, 2.0, n)
    b = rng.uniform(-1.0, 1.0, n) * np.sqrt(a * c)          # mostly positive definite
    conics = np.stack([a, b, c], 1)
    conics[:20, 1] = 1.5 * np.sqrt(a[:20] * c[:20])          # indefinite
    conics[20:40] = [[1e3, 0.0, 1e-4]] * 20                  # too anisotropic: whole tile
    opacities = rng.uniform(0.0, 1.0, n)
    opacities[40:50] = 0.0                                   # log(0): empty box
    opacities[50:60] = 1.0 / 255.0 * 0.5                     # below the skip: empty box
    return conics, opacities


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_numba_twin_equals_numpy(rng, dtype):
    conics, opacities = _conics_and_opacities(rng, 5000)
    conics, opacities = conics.astype(dtype), opacities.astype(dtype)
    ref = [x.astype(dtype) for x in cut_and_box(conics, opacities)]
    got = cut_and_box_numba(conics, opacities, dtype)
    for name, r, g in zip(("cut", "hx", "hy"), ref, got):
        assert g.dtype == dtype, name
        np.testing.assert_array_equal(np.isinf(g), np.isinf(r), err_msg=name)
        fin = np.isfinite(r)
        np.testing.assert_allclose(g[fin], r[fin], rtol=1e-14 if dtype == np.float64 else 0,
                                   err_msg=name)


def test_special_cases(rng):
    conics, opacities = _conics_and_opacities(rng, 100)
    cut, hx, hy = cut_and_box_numba(conics, opacities, np.float64)
    assert np.all(hx[40:60] == -1.0) and np.all(hy[40:60] == -1.0)        # o < 1/255
    assert np.all(np.isinf(hx[:20])) and np.all(np.isinf(hy[20:40]))     # whole tile
    assert np.isneginf(cut[40])
    # a hand case: isotropic Q = I, o = 1: cut = log 255 + 1e-3, box sqrt(2 * 1.01 cut)
    cut, hx, hy = cut_and_box_numba(np.array([[1.0, 0.0, 1.0]]), np.array([1.0]), np.float64)
    assert cut[0] == pytest.approx(np.log(255.0) + 1e-3, rel=1e-15)
    assert hx[0] == pytest.approx(np.sqrt(2 * 1.01 * cut[0]), rel=1e-15) and hy[0] == hx[0]
