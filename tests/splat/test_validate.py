"""validate_gaussians: shapes, finite values, opacity range, named first bad index."""

import numpy as np
import pytest

from rwref.splat.validate import validate_gaussians


def good(n=4, c=3):
    rng = np.random.default_rng(0)
    return dict(means=rng.standard_normal((n, 3)), quats=rng.standard_normal((n, 4)),
                scales=rng.uniform(0.1, 1, (n, 3)), opacities=rng.uniform(0, 1, n),
                colors=rng.uniform(0, 1, (n, c)))


def test_valid_input_returns_n():
    assert validate_gaussians(**good()) == 4
    g = good(n=2)
    assert validate_gaussians(g["means"], g["quats"], g["scales"]) == 2
    g["opacities"][:] = [0.0, 1.0]          # the closed interval is allowed
    g["quats"][0] = 0.0                     # a zero quaternion is allowed
    assert validate_gaussians(**g) == 2


@pytest.mark.parametrize("name,index", [("means", (2, 1)), ("quats", (0, 3)), ("scales", (2, 0)),
                                        ("opacities", (1,)), ("colors", (2, 2))])
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_names_array_and_first_index(name, index, value):
    g = good()
    g[name][index] = value
    later = tuple(i + 1 if k == 0 else i for k, i in enumerate(index))  # a second, later bad entry
    g[name][later] = value
    with pytest.raises(ValueError, match=rf"{name}: non-finite value .* at index \({index[0]},"):
        validate_gaussians(**g)


@pytest.mark.parametrize("value,index", [(1.5, 2), (-1e-3, 0)])
def test_opacity_out_of_range(value, index):
    g = good()
    g["opacities"][index] = value
    g["opacities"][3] = 7.0
    with pytest.raises(ValueError, match=rf"opacities: value .* at index \({index},\) is outside"):
        validate_gaussians(**g)


def test_shapes_are_checked():
    g = good()
    with pytest.raises(ValueError, match="quats: axis 1 has size 3, expected 4"):
        validate_gaussians(g["means"], g["quats"][:, :3], g["scales"])
    with pytest.raises(ValueError, match=r"scales: axis 0 \(N\) has size 3, but N=4"):
        validate_gaussians(g["means"], g["quats"], g["scales"][:3])
    with pytest.raises(ValueError, match="opacities: expected 1 dims"):
        validate_gaussians(g["means"], g["quats"], g["scales"], g["opacities"][:, None])
    with pytest.raises(ValueError, match=r"colors: axis 0 \(N\)"):
        validate_gaussians(g["means"], g["quats"], g["scales"], colors=g["colors"][:2])
    with pytest.raises(TypeError, match="means: expected float32 or float64"):
        validate_gaussians(g["means"].astype(np.int64), g["quats"], g["scales"])
    with pytest.raises(TypeError, match="means: expected a numpy array"):
        validate_gaussians(g["means"].tolist(), g["quats"], g["scales"])
