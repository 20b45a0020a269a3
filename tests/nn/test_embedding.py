"""Tests for rwref.nn.embedding: lookup, scatter-add backward, bad indices."""

import numpy as np
import pytest

from rwref.nn.embedding import Embedding, embedding_backward, embedding_forward
from rwref.nn.gradcheck import assert_gradcheck, assert_gradcheck_module


@pytest.mark.parametrize("idx_shape,V,D", [((5,), 4, 3), ((2, 3), 7, 1), ((2, 3, 2), 3, 5)])
def test_gradcheck_every_entry(idx_shape, V, D, rng):
    indices = rng.integers(0, V, idx_shape)
    table = rng.standard_normal((V, D))
    assert_gradcheck(embedding_forward, embedding_backward,
                     {"indices": indices, "table": table}, rng=rng)


def test_lookup_values():
    table = np.arange(12.0).reshape(4, 3)
    out, _ = embedding_forward(np.array([[3, 0], [1, 1]]), table)
    np.testing.assert_array_equal(out, [[[9, 10, 11], [0, 1, 2]], [[3, 4, 5], [3, 4, 5]]])
    assert out.shape == (2, 2, 3)


def test_repeated_indices_accumulate():
    table = np.zeros((4, 2))
    indices = np.array([1, 1, 1, 3, 1], dtype=np.uint8)
    _, cache = embedding_forward(indices, table)
    dout = np.array([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0], [5.0, 50.0], [4.0, 40.0]])
    dtable = embedding_backward(dout, cache).dtable
    np.testing.assert_array_equal(dtable, [[0, 0], [10, 100], [0, 0], [5, 50]])
    # The plausible wrong implementation (buffered fancy +=) loses repeats.
    wrong = np.zeros((4, 2))
    wrong[indices] += dout
    assert not np.array_equal(wrong, dtable)


def test_brute_force_backward(rng):
    V, D = 5, 3
    indices = rng.integers(0, V, (4, 6))
    dout = rng.standard_normal((4, 6, D))
    _, cache = embedding_forward(indices, rng.standard_normal((V, D)))
    expected = np.zeros((V, D))
    for pos in np.ndindex(indices.shape):
        expected[indices[pos]] += dout[pos]
    np.testing.assert_allclose(embedding_backward(dout, cache).dtable, expected, rtol=1e-14)


def test_module_gradcheck_and_init(rng):
    m = Embedding(rng, 6, 4).astype(np.float64)
    assert m.params["table"].shape == (6, 4)
    indices = rng.integers(0, 6, (2, 5))
    assert_gradcheck_module(m, {"indices": indices}, rng=rng)
    m32 = Embedding(np.random.default_rng(0), 6, 4)
    assert m32.params["table"].dtype == np.float32


def test_bad_indices():
    table = np.ones((4, 2))
    with pytest.raises(ValueError, match=r"indices: index 4 at position \(1,\) is outside \[0, 4\)"):
        embedding_forward(np.array([0, 4]), table)
    with pytest.raises(ValueError, match="index -1"):
        embedding_forward(np.array([[0], [-1]]), table)
    with pytest.raises(TypeError, match="indices: expected an integer dtype, got float64"):
        embedding_forward(np.array([0.0, 1.0]), table)
    with pytest.raises(TypeError, match="integer dtype, got bool"):
        embedding_forward(np.array([True, False]), table)
    with pytest.raises(TypeError, match="indices: expected a numpy integer array"):
        embedding_forward([0, 1], table)
    with pytest.raises(ValueError, match="table"):
        embedding_forward(np.array([0]), np.ones(4))
    with pytest.raises(ValueError, match="table: non-finite"):
        embedding_forward(np.array([0]), np.full((2, 2), np.nan))
    _, cache = embedding_forward(np.array([0, 1]), table)
    with pytest.raises(ValueError, match="dout"):
        embedding_backward(np.ones((2, 3)), cache)
