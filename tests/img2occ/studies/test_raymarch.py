"""The NeRF-style ray marcher (the Table 5 baseline): hand case, consistency, gradcheck."""

import numpy as np
import pytest

from rwref.config import GridConfig
from rwref.img2occ.studies.raymarch import (density_from_logit, raymarch_backward,
                                            raymarch_forward, trilinear_matrix)
from rwref.nn.gradcheck import assert_gradcheck

GRID = GridConfig((0.0, -2.0, -2.0), (8.0, 2.0, 2.0), 1.0)       # 8 x 4 x 4 voxels
VIEW = np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]])  # looks along +x
K = np.array([[4.0, 0, 2], [0, 4, 2], [0, 0, 1]])                 # 4 x 4 image
BG = np.array([0.0, 0.0, 1.0])


def test_trilinear_matrix_reads_centres_exactly():
    pts = np.array([[2.5, -0.5, 0.5], [3.0, -0.5, 0.5], [-1.0, 0, 0]])
    A = trilinear_matrix(pts, GRID).toarray()
    vol = np.arange(GRID.num_voxels, dtype=float)
    X, Y, Z = GRID.shape
    idx = lambda i, j, k: (i * Y + j) * Z + k                       # noqa: E731
    assert (A @ vol)[0] == vol[idx(2, 1, 2)]
    assert (A @ vol)[1] == pytest.approx(0.5 * (vol[idx(2, 1, 2)] + vol[idx(3, 1, 2)]))
    assert (A @ vol)[2] == 0.0                                       # outside: empty


def test_constant_density_hand_case():
    """A constant sigma everywhere in the grid: every sample inside it has the same alpha."""
    sigma = np.full(GRID.shape, 0.7)
    sem = np.zeros((3,) + GRID.shape)
    sem[0] = 1.0
    S_, near, far = 8, 1.0, 7.0
    (S, D), c = raymarch_forward(sigma, sem, GRID, VIEW, K, 4, 4, BG, n_samples=S_, near=near,
                                 far=far)
    # the central pixel (1, 1) ray: direction (1, 0.125, 0.125) per unit z
    r = np.linalg.norm([1, 0.125, 0.125])
    z = near + (np.arange(S_) + 0.5) * (far - near) / S_
    inside = c.A[S_ * 5:S_ * 6].sum(axis=1).A.ravel() > 0.999       # pixel 5 = (1, 1)
    a = np.where(inside, 1 - np.exp(-0.7 * (far - near) / S_ * r), 0.0)
    T = np.cumprod(np.concatenate([[1.0], 1 - a[:-1]]))
    np.testing.assert_allclose(D[1, 1], np.sum(T * a * z))
    np.testing.assert_allclose(S[1, 1, 0], np.sum(T * a))
    np.testing.assert_allclose(S[1, 1].sum(), 1.0)


def test_one_voxel_of_density_from_logit_has_the_gaussian_opacity():
    o = 0.8
    sigma = density_from_logit(np.log(o / (1 - o)), 0.4)
    assert 1 - np.exp(-sigma * 0.4) == pytest.approx(o)


def test_raymarch_gradcheck(rng):
    sigma = rng.uniform(0.1, 1.5, GRID.shape)
    sem = rng.random((3,) + GRID.shape)

    def forward(sigma, sem):
        return raymarch_forward(sigma, sem, GRID, VIEW, K, 4, 4, BG, n_samples=12, near=1.0,
                                far=7.0)

    def backward(dy, cache):
        ds, dsem = raymarch_backward(dy[0], dy[1], cache)
        return {"dsigma": ds, "dsem": dsem}

    assert_gradcheck(forward, backward, {"sigma": sigma, "sem": sem})
