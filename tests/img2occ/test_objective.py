"""The objective as a list of named terms (``rwref.img2occ.objective``): the order, the
skipped weight-0 terms, the total as the weighted sum in list order."""

import numpy as np
import pytest

from rwref.img2occ.objective import Img2OccObjective

WEIGHTS = dict(class_weights=np.linspace(0.5, 2.0, 18), depth_weight=0.8, depth_net_weight=0.6,
               metric_depth_weight=0.4, termination_weight=0.7, sem2d_weight=0.5,
               free_space_weight=0.9)


def test_terms_in_the_order_they_are_added(toy):
    _, model, _, _ = toy
    obj = Img2OccObjective(model, **WEIGHTS, neighbour_weight=0.3)
    assert [(t.name, t.weight) for t in obj.terms] == [
        ("eq7", 1.0), ("dn", 0.6), ("md", 0.4), ("term", 0.7), ("s2d", 0.5), ("fs", 0.9),
        ("nb", 0.3)]
    assert [t.name for t in obj.terms if t.depth2] == ["term"]
    assert [t.name for t in obj.terms if t.neighbours] == ["nb"]


def test_the_total_is_the_weighted_sum_in_list_order(toy):
    _, model, inputs, targets = toy
    obj = Img2OccObjective(model, **WEIGHTS)
    values, _, maps, cache = obj.run(inputs, targets)
    # no neighbours given: L_nb is skipped though its weight is 1
    assert [t.name for t, _ in cache.terms] == ["eq7", "dn", "md", "term", "s2d", "fs"]
    assert maps.depth2 is not None
    want = values.sem + 0.8 * values.dep
    for name, w in (("dn", 0.6), ("md", 0.4), ("term", 0.7), ("s2d", 0.5), ("fs", 0.9)):
        assert getattr(values, name) > 0
        want = want + w * getattr(values, name)
    assert values.total == want and values.nb == 0.0
    assert obj.forward(inputs, targets)[0] == values.total


def test_weight_zero_terms_are_neither_evaluated_nor_differentiated(toy):
    _, model, inputs, targets = toy
    paper = Img2OccObjective(model)                       # Eq. 7 alone
    values, _, maps, cache = paper.run(inputs, targets)
    assert [t.name for t, _ in cache.terms] == ["eq7"]
    assert maps.depth2 is None                            # no second moment rendered
    assert values.total == values.sem + values.dep
    assert values[3:] == (0.0,) * 6
    with pytest.raises(KeyError, match="'term' was not evaluated"):
        cache.term("term")
    g = paper.backward(1.0, cache)[1]
    assert set(g) == set(model.params)
    assert not g["sem2d.W"].any()                         # only L_s2d reaches the 2D head
