"""rwref's auxiliary loss terms (``rwref.img2occ.auxiliary_losses``): L_dn and its
feature-pixel depth targets, L_md, L_term and the free-space prior L_fs, by hand and
by gradcheck."""

import numpy as np
import pytest

from rwref.img2occ.auxiliary_losses import (depth_distribution_loss_backward,
                                            depth_distribution_loss_forward,
                                            free_space_loss_backward, free_space_loss_forward,
                                            metric_depth_loss_backward, metric_depth_loss_forward,
                                            termination_loss_backward, termination_loss_forward)
from rwref.img2occ.inputs import feature_depth
from rwref.img2occ.lifting import DepthBins
from rwref.nn.gradcheck import assert_gradcheck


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
