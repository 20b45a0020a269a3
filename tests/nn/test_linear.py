import numpy as np
import pytest

from rwref.nn.gradcheck import assert_gradcheck
from rwref.nn.linear import linear_backward, linear_forward


def test_hand_computed():
    x = np.array([[1.0, 2.0]])
    W = np.array([[1.0, 0.0], [0.5, -1.0], [2.0, 3.0]])
    b = np.array([0.0, 1.0, -1.0])
    y, cache = linear_forward(x, W, b)
    assert np.allclose(y, [[1.0, -0.5, 7.0]])
    g = linear_backward(np.array([[1.0, 0.0, 1.0]]), cache)
    assert np.allclose(g.dx, [[3.0, 3.0]])
    assert np.allclose(g.dW, [[1, 2], [0, 0], [1, 2]])
    assert np.allclose(g.db, [1, 0, 1])


@pytest.mark.parametrize("shape", [(1, 3), (4, 3), (2, 5, 3)])
def test_gradcheck(rng, shape):
    x = rng.standard_normal(shape)
    W = rng.standard_normal((2, 3))
    assert_gradcheck(linear_forward, linear_backward, dict(x=x, W=W, b=rng.standard_normal(2)))
    assert_gradcheck(lambda x, W: linear_forward(x, W), linear_backward, dict(x=x, W=W))


def test_bad_shapes():
    with pytest.raises(ValueError, match="x: axis 1 .*C_in"):
        linear_forward(np.zeros((2, 4)), np.zeros((3, 5)))
    with pytest.raises(ValueError, match="non-finite"):
        linear_forward(np.full((2, 5), np.inf), np.zeros((3, 5)))
