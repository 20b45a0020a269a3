"""Eq. 6-7: the semantic NLL on rendered probabilities and the total loss."""

import numpy as np
import pytest

from rwref.img2occ.losses import (PROB_EPS, img2occ_loss_backward, img2occ_loss_forward,
                                  semantic_nll_backward, semantic_nll_forward)
from rwref.nn.gradcheck import assert_gradcheck
from rwref.nn.pearson import pearson_depth_loss_forward


def _maps(rng, V=2, H=3, W=4, C=5):
    S = rng.dirichlet(np.ones(C), size=(V, H, W))
    labels = rng.integers(0, C, (V, H, W))
    mask = rng.random((V, H, W)) < 0.6
    return S, labels, mask


def test_semantic_nll_hand_case():
    S = np.zeros((1, 1, 3, 3))
    S[0, 0, 0] = [0.5, 0.25, 0.25]
    S[0, 0, 1] = [0.1, 0.8, 0.1]
    S[0, 0, 2] = [1.0, 0.0, 0.0]
    labels = np.array([[[0, 1, 2]]])
    mask = np.array([[[True, True, False]]])              # the third pixel is unlabelled
    loss, _ = semantic_nll_forward(S, labels, mask)
    assert loss == pytest.approx(-(np.log(0.5 + PROB_EPS) + np.log(0.8 + PROB_EPS)) / 2)
    w = np.array([2.0, 1.0, 1.0])
    loss_w, _ = semantic_nll_forward(S, labels, mask, w)
    assert loss_w == pytest.approx(-(2 * np.log(0.5 + PROB_EPS) + np.log(0.8 + PROB_EPS)) / 3)
    # nothing rendered at a labelled pixel: S = one-hot free, finite thanks to eps
    loss0, c = semantic_nll_forward(S, np.array([[[1, 1, 1]]]), np.array([[[False, False, True]]]))
    assert loss0 == pytest.approx(-np.log(PROB_EPS))
    assert np.isfinite(semantic_nll_backward(1.0, c)).all()


def test_semantic_nll_gradcheck(rng):
    _, labels, mask = _maps(rng)
    # probabilities kept >= 0.2: -log has a large third derivative near 0, which would
    # dominate the central difference's truncation error
    S = rng.uniform(0.2, 1.0, (2, 3, 4, 5))
    w = rng.uniform(0.5, 2.0, 5)

    def forward(S):
        return semantic_nll_forward(S, labels, mask, w)

    def backward(dl, cache):
        return {"dS": semantic_nll_backward(dl, cache)}

    assert_gradcheck(forward, backward, {"S": S})
    _, cache = forward(S)
    assert (semantic_nll_backward(1.0, cache)[~mask] == 0).all()


def test_total_loss_is_eq7_and_gradchecks(rng):
    _, labels, mask = _maps(rng, C=18)
    S = rng.uniform(0.2, 1.0, (2, 3, 4, 18))
    depth = rng.uniform(1, 30, (2, 3, 4))
    target = rng.uniform(1, 30, (2, 3, 4))
    vals, _ = img2occ_loss_forward(S, depth, labels, target, mask, depth_weight=0.7)
    l_sem, _ = semantic_nll_forward(S, labels, mask)
    l_dep, _ = pearson_depth_loss_forward(depth, target, mask)
    assert vals.total == pytest.approx(l_sem + 0.7 * l_dep)
    assert vals.sem == pytest.approx(l_sem) and vals.dep == pytest.approx(l_dep)

    def forward(S, depth):
        v, cache = img2occ_loss_forward(S, depth, labels, target, mask, depth_weight=0.7)
        return np.float64(v.total), cache

    def backward(dl, cache):
        ds, dd = img2occ_loss_backward(dl, cache)
        return {"dS": ds, "ddepth": dd}

    assert_gradcheck(forward, backward, {"S": S, "depth": depth})


def test_loss_input_checks(rng):
    S, labels, mask = _maps(rng)
    with pytest.raises(TypeError, match="mask"):
        semantic_nll_forward(S, labels, mask.astype(int))
    with pytest.raises(ValueError, match="outside"):
        semantic_nll_forward(S, np.full_like(labels, 7), mask)
