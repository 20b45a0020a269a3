"""Eq. 6-7: the semantic NLL on rendered probabilities and the total loss."""

import numpy as np
import pytest

from rwref.img2occ.inputs import feature_depth
from rwref.img2occ.lifting import DepthBins
from rwref.img2occ.losses import (PROB_EPS, depth_distribution_loss_backward,
                                  depth_distribution_loss_forward, img2occ_loss_backward,
                                  img2occ_loss_forward, metric_depth_loss_backward,
                                  metric_depth_loss_forward, semantic_nll_backward,
                                  semantic_nll_forward, termination_loss_backward,
                                  termination_loss_forward)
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


def test_feature_depth_takes_the_nearest_point_per_block():
    depth = np.zeros((1, 4, 8))
    mask = np.zeros((1, 4, 8), bool)
    depth[0, 1, 1], depth[0, 3, 2] = 7.0, 5.0          # block (0, 0): nearest is 5
    depth[0, 0, 5] = 9.0                               # block (0, 1)
    depth[0, 2, 6] = 3.0                               # not supervising (mask off)
    mask[0, 1, 1] = mask[0, 3, 2] = mask[0, 0, 5] = True
    np.testing.assert_array_equal(feature_depth(depth, mask), [[[5.0, 9.0]]])


def test_depth_distribution_loss(rng):
    bins = DepthBins(1.0, 9.0, 5)                      # centres 1, 3, 5, 7, 9
    logits = rng.standard_normal((2, 5, 2, 3))
    d = np.zeros((2, 2, 3))
    d[0, 0, 0], d[1, 1, 2], d[0, 1, 1] = 4.0, 20.0, 3.0   # between bins, beyond the range, on a bin
    loss, cache = depth_distribution_loss_forward(logits, d, bins)
    logp = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
    want = -(0.5 * logp[0, 1, 0, 0] + 0.5 * logp[0, 2, 0, 0] + logp[1, 4, 1, 2] + logp[0, 1, 1, 1]) / 3
    assert loss == pytest.approx(want)

    def forward(logits):
        return depth_distribution_loss_forward(logits, d, bins)

    def backward(dl, c):
        return {"dlogits": depth_distribution_loss_backward(dl, c)}

    assert_gradcheck(forward, backward, {"logits": logits})


def test_metric_depth_loss(rng):
    D = np.array([[[10.0, 4.0, 7.0]]])
    d = np.array([[[8.0, 5.0, 1.0]]])
    mask = np.array([[[True, True, False]]])
    loss, cache = metric_depth_loss_forward(D, d, mask)
    assert loss == pytest.approx((2 / 8 + 1 / 5) / 2)
    np.testing.assert_allclose(metric_depth_loss_backward(1.0, cache), [[[1 / 16, -1 / 10, 0]]])
    D = rng.uniform(1, 30, (2, 3, 4))
    d = rng.uniform(1, 30, (2, 3, 4))
    mask = rng.random((2, 3, 4)) < 0.7
    assert np.abs(D - d)[mask].min() > 1e-3            # away from the kink D = d

    def forward(D):
        return metric_depth_loss_forward(D, d, mask)

    def backward(dl, c):
        return {"dD": metric_depth_loss_backward(dl, c)}

    assert_gradcheck(forward, backward, {"D": D})


def test_termination_loss_is_the_expected_squared_error(rng):
    # one pixel whose ray stops at z = 4 with weight 0.5 and at z = 8 with weight 0.25
    w, z, d = np.array([0.5, 0.25]), np.array([4.0, 8.0]), 5.0
    A, D, D2 = w.sum(), (w * z).sum(), (w * z * z).sum()
    loss, _ = termination_loss_forward(np.array([[[D]]]), np.array([[[D2]]]), np.array([[[A]]]),
                                       np.array([[[d]]]), np.array([[[True]]]))
    assert loss == pytest.approx(np.sum(w * (z - d) ** 2) / d ** 2)
    # all the weight at d costs nothing
    zero, _ = termination_loss_forward(np.array([[[d]]]), np.array([[[d * d]]]), np.array([[[1.0]]]),
                                       np.array([[[d]]]), np.array([[[True]]]))
    assert zero == pytest.approx(0.0, abs=1e-12)
    D, D2, A = rng.uniform(1, 9, (2, 3, 4)), rng.uniform(1, 80, (2, 3, 4)), rng.uniform(0, 1, (2, 3, 4))
    d, mask = rng.uniform(1, 30, (2, 3, 4)), rng.random((2, 3, 4)) < 0.7

    def forward(D, D2, A):
        return termination_loss_forward(D, D2, A, d, mask)

    def backward(dl, c):
        dd, dd2, da = termination_loss_backward(dl, c)
        return {"dD": dd, "dD2": dd2, "dA": da}

    assert_gradcheck(forward, backward, {"D": D, "D2": D2, "A": A})


def test_free_space_prior_value_and_gradcheck():
    from rwref.img2occ.losses import free_space_loss_backward, free_space_loss_forward
    from rwref.nn.gradcheck import assert_gradcheck
    dens = np.array([[[0.0, 2.0]], [[-1.0, 5.0]]])           # (2, 1, 2)
    seen = np.array([[[True, True]], [[False, True]]])
    loss, _ = free_space_loss_forward(dens, seen)
    sig = 1 / (1 + np.exp(-np.array([0.0, 2.0, 5.0])))
    assert loss == pytest.approx(sig.mean(), rel=1e-12)        # unseen voxels do not count
    rng = np.random.default_rng(4)
    dens = rng.normal(0, 2, (3, 4, 2))
    seen = rng.random((3, 4, 2)) > 0.3
    assert_gradcheck(lambda d: free_space_loss_forward(d, seen),
                     lambda dy, c: {"dd": free_space_loss_backward(dy, c)}, {"d": dens})
    _, c = free_space_loss_forward(dens, seen)
    assert (free_space_loss_backward(1.0, c)[~seen] == 0).all()
    loss0, c0 = free_space_loss_forward(dens, np.zeros_like(seen))     # nothing seen
    assert loss0 == 0 and (free_space_loss_backward(1.0, c0) == 0).all()
    with pytest.raises(ValueError, match="density_logit"):
        free_space_loss_forward(np.full((2, 2, 2), np.nan), seen[:2, :2])
