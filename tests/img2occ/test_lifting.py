"""2D -> 3D lifting: the hand case on the optical axis, depth weighting, visibility
averaging, gradcheck."""

import numpy as np
import pytest

from rwref.img2occ.geometry import lifting_coords
from rwref.img2occ.lifting import DepthBins, depth_bin_coords, lift_backward, lift_forward
from rwref.nn.bilinear import bilinear_sample_forward
from rwref.nn.gradcheck import assert_gradcheck

# Two cameras at the ego origin (1.5 m up): camera 0 looks along +x, camera 1 along +y.
C2E = np.array([[[0.0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.5], [0, 0, 0, 1]],
                [[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 1.5], [0, 0, 0, 1]]])
# The principal point (14, 10) is the centre of feature pixel (2, 3) at stride 4.
K = np.repeat(np.array([[[20.0, 0, 14], [0, 20, 10], [0, 0, 1]]]), 2, axis=0)
BINS = DepthBins(1.0, 9.0, 5)              # centres 1, 3, 5, 7, 9 m


def _features(rng, C=3):
    return rng.standard_normal((2, C, 6, 8))


def _uniform(D=5):
    return np.full((2, D, 6, 8), 1.0 / D)


def _lift(F, Q, pts, c2e=C2E):
    coords, front, z = lifting_coords(pts, c2e, K, stride=4)
    return lift_forward(F, Q, coords, front, z, BINS), coords


def test_depth_bin_coords():
    b, t, inside = depth_bin_coords(np.array([[1.0, 2.0, 8.5, 9.0, 0.5, 9.5]]), BINS)
    assert b.tolist() == [[0, 0, 3, 3, 0, 0]]
    np.testing.assert_allclose(t, [[0, 0.5, 0.75, 1.0, 0, 0]])
    assert inside.tolist() == [[True, True, True, True, False, False]]


def test_voxel_on_the_optical_axis_samples_the_principal_point(rng):
    F = _features(rng)
    pts = np.array([[5.0, 0.0, 1.5]])     # on camera 0's axis, behind camera 1's image plane
    ((vol, count), _), coords = _lift(F, _uniform(), pts)
    np.testing.assert_allclose(coords[0, 0], [3.5, 2.5])
    assert count.tolist() == [1]
    # a uniform depth distribution gives evidence 1: the plain feature comes through
    np.testing.assert_allclose(vol[:3, 0], F[0, :, 2, 3])
    np.testing.assert_allclose(vol[3, 0], 1.0)


def test_depth_weighting_hand_case(rng):
    F = _features(rng)
    Q = np.zeros((2, 5, 6, 8))
    Q[:, 2] = 1.0                          # every pixel is sure the surface is at 5 m
    pts = np.array([[5.0, 0.0, 1.5],       # on the axis at z = 5: evidence D * 1 = 5
                    [4.0, 0.0, 1.5],       # z = 4, halfway to the 3 m bin: 5 * 0.5
                    [7.0, 0.0, 1.5],       # z = 7: bin 3 holds 0 -> no evidence
                    [10.0, 0.0, 1.5]])     # z = 10 > 9 m: outside the depth range
    ((vol, count), _), _ = _lift(F, Q, pts)
    assert count.tolist() == [1, 1, 1, 1]
    np.testing.assert_allclose(vol[3], [5.0, 2.5, 0.0, 0.0])
    np.testing.assert_allclose(vol[:3, 0], 5.0 * F[0, :, 2, 3])


def test_visibility_average_over_the_cameras_that_see_the_voxel(rng):
    F, Q = _features(rng), _uniform()
    pts = np.array([[5.0, 5.0, 1.5],     # 45 deg left: u = -6 for camera 0, u = 34 > 32 for camera 1
                    [5.0, 0.5, 1.5],     # camera 0 only (u = 12); camera 1 sees it at z = 0.5, far out
                    [-5.0, -5.0, 1.5]])  # behind both cameras
    ((vol, count), _), coords = _lift(F, Q, pts)
    assert count.tolist() == [0, 1, 0]
    np.testing.assert_array_equal(vol[:, [0, 2]], 0.0)
    (s, _), _ = bilinear_sample_forward(F, coords)
    np.testing.assert_allclose(vol[:3, 1], s[0, 1])

    # A stereo pair (camera 1 moved 0.4 m to the right of camera 0, both looking along +x)
    # sees the point twice: the volume feature is the mean of the two samples.
    c2e = C2E.copy()
    c2e[1] = C2E[0]
    c2e[1, 1, 3] = -0.4
    ((vol, count), _), coords = _lift(F, Q, np.array([[5.0, -0.2, 1.5]]), c2e)
    (s, valid), _ = bilinear_sample_forward(F, coords)
    assert count.tolist() == [2] and valid.all()
    np.testing.assert_allclose(vol[:3, 0], 0.5 * (s[0, 0] + s[1, 0]))
    # a camera flagged "behind" is left out of the mean (not averaged in as a zero)
    coords, _, z = lifting_coords(np.array([[5.0, -0.2, 1.5]]), c2e, K, stride=4)
    (vol1, count1), _ = lift_forward(F, Q, coords, np.array([[True], [False]]), z, BINS)
    assert count1.tolist() == [1]
    np.testing.assert_allclose(vol1[:3, 0], s[0, 0])


def test_lift_gradcheck(rng):
    F = _features(rng)
    Q = rng.dirichlet(np.ones(5), size=(2, 6, 8)).transpose(0, 3, 1, 2).copy()
    pts = np.stack([rng.uniform(0.5, 11, 40), rng.uniform(-3, 3, 40), rng.uniform(0, 3, 40)], 1)
    pts = np.vstack([pts, pts[:, [1, 0, 2]]])         # some for camera 1 too
    coords, front, z = lifting_coords(pts, C2E, K, stride=4)
    (vol, count), cache = lift_forward(F, Q, coords, front, z, BINS)
    assert (count == 0).any() and (count == 1).any()
    assert (~cache.inside & front).any() and cache.inside.any()

    def forward(features, depth_probs):
        (v, _), c = lift_forward(features, depth_probs, coords, front, z, BINS)
        return v, c

    assert_gradcheck(forward, lift_backward, {"features": F, "depth_probs": Q})


def test_lift_input_checks(rng):
    F, Q = _features(rng), _uniform()
    coords, z = np.zeros((2, 3, 2)), np.ones((2, 3))
    with pytest.raises(TypeError, match="in_front"):
        lift_forward(F, Q, coords, np.ones((2, 3)), z, BINS)
    with pytest.raises(ValueError, match="in_front"):
        lift_forward(F, Q, coords, np.ones((1, 3), bool), z, BINS)
    with pytest.raises(ValueError, match="depth_probs"):
        lift_forward(F, Q[:, :4], coords, np.ones((2, 3), bool), z, BINS)
