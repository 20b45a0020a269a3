import numpy as np

from rwref.nn.linear import Linear
from rwref.nn.module import Module, PrefixView


class _Two(Module):
    def __init__(self, rng):
        super().__init__()
        self.add("first", Linear(rng, 3, 4))
        self.add("second", Linear(rng, 4, 2))


def test_children_share_the_root_store(rng):
    m = _Two(rng)
    assert sorted(m.params) == ["first.W", "first.b", "second.W", "second.b"]
    # replacing an array in the root is seen by the child (one store of truth)
    m.params["first.W"] = np.ones((4, 3), np.float32)
    assert np.array_equal(m.first.params["W"], np.ones((4, 3)))
    # in-place updates too
    m.params["second.b"] += 1.0
    assert np.array_equal(m.second.params["b"], np.ones(2))
    assert m.num_params() == 4 * 3 + 4 + 2 * 4 + 2


def test_same_seed_same_init():
    a = _Two(np.random.default_rng(7))
    b = _Two(np.random.default_rng(7))
    for k in a.params:
        assert np.array_equal(a.params[k], b.params[k])


def test_prefix_view_iteration():
    base = {"a.x": 1, "a.y": 2, "b.x": 3}
    v = PrefixView(base, "a.")
    assert sorted(v) == ["x", "y"] and len(v) == 2 and v["y"] == 2
