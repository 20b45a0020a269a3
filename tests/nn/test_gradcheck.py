"""The shared gradcheck must pass correct gradients and catch wrong ones."""

import numpy as np
import pytest

from rwref.nn.gradcheck import (TOLERANCES, assert_gradcheck, assert_gradcheck_module, gradcheck,
                                random_cotangent)
from rwref.nn.linear import Linear, linear_backward, linear_forward


def _square(x):
    return x * x, x


def test_correct_gradient_passes(rng):
    x = rng.standard_normal((3, 4))
    report = assert_gradcheck(_square, lambda dy, x: {"dx": 2 * x * dy}, {"x": x})
    assert report.passed and report.max_rel < 1e-8


def test_wrong_gradient_fails_and_names_worst_entry(rng):
    x = rng.uniform(0.5, 1.0, (3, 4))

    def bad_backward(dy, x):
        g = 2 * x * dy
        g[1, 2] *= 1.01   # one entry 1% off
        return {"dx": g}

    report = gradcheck(_square, bad_backward, {"x": x})
    assert not report.passed
    assert report.inputs[0].worst_index == (1, 2)
    with pytest.raises(AssertionError, match="FAILED"):
        assert_gradcheck(_square, bad_backward, {"x": x})


def test_every_entry_is_checked(rng):
    # an error in the very last entry must be found
    x = rng.uniform(0.5, 1.0, (5, 7))

    def bad_backward(dy, x):
        g = 2 * x * dy
        g[-1, -1] += 1e-3
        return {"dx": g}

    assert not gradcheck(_square, bad_backward, {"x": x}).passed


def test_rejects_float32_inputs(rng):
    with pytest.raises(TypeError, match="float64"):
        gradcheck(_square, lambda dy, x: {"dx": 2 * x * dy}, {"x": np.ones(3, np.float32)},
                  wrt=["x"])


def test_detects_in_place_mutation(rng):
    def mutating(x):
        x += 1.0
        return x.copy(), None

    with pytest.raises(AssertionError, match="in place"):
        gradcheck(mutating, lambda dy, c: {"dx": dy}, {"x": rng.standard_normal(3)})


def test_missing_gradient_key_is_an_error(rng):
    with pytest.raises(KeyError, match="dx"):
        gradcheck(_square, lambda dy, x: {"dy": dy}, {"x": rng.standard_normal(3)})


def test_multiple_outputs_tuple_and_dict(rng):
    x = rng.standard_normal(4)

    def fwd(x):
        return {"a": np.sin(x), "b": (x ** 3,)}, x

    def bwd(dy, x):
        return {"dx": np.cos(x) * dy["a"] + 3 * x ** 2 * dy["b"][0]}

    assert assert_gradcheck(fwd, bwd, {"x": x}).passed


def test_linear_op_and_module(rng):
    x = rng.standard_normal((2, 3, 4))
    W = rng.standard_normal((5, 4))
    b = rng.standard_normal(5)
    assert_gradcheck(linear_forward, linear_backward, dict(x=x, W=W, b=b))
    layer = Linear(rng, 4, 5).astype(np.float64)
    report = assert_gradcheck_module(layer, {"x": x})
    assert {r.name for r in report.inputs} == {"x", "W", "b"}


def test_module_grads_keys_must_match_params(rng):
    layer = Linear(rng, 3, 2).astype(np.float64)
    original = layer.backward
    layer.backward = lambda dy, c: (original(dy, c)[0], {"W": original(dy, c)[1]["W"]})
    with pytest.raises(AssertionError, match="params keys"):
        assert_gradcheck_module(layer, {"x": rng.standard_normal((2, 3))})


def test_cotangent_structure(rng):
    out = {"a": np.zeros((2, 3)), "b": (np.zeros(4), np.zeros(1))}
    cot = random_cotangent(out, rng)
    assert cot["a"].shape == (2, 3) and cot["b"][0].shape == (4,)


def test_tolerance_table_has_default():
    assert TOLERANCES["default"].rtol <= 1e-6
