"""2D -> 3D lifting: the hand case on the optical axis, visibility averaging, gradcheck."""

import numpy as np
import pytest

from rwref.img2occ.geometry import lifting_coords
from rwref.img2occ.lifting import lift_backward, lift_forward
from rwref.nn.gradcheck import assert_gradcheck

# Two cameras at the ego origin (1.5 m up): camera 0 looks along +x, camera 1 along +y.
C2E = np.array([[[0.0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.5], [0, 0, 0, 1]],
                [[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 1.5], [0, 0, 0, 1]]])
# The principal point (14, 10) is the centre of feature pixel (2, 3) at stride 4.
K = np.repeat(np.array([[[20.0, 0, 14], [0, 20, 10], [0, 0, 1]]]), 2, axis=0)


def _features(rng, C=3):
    return rng.standard_normal((2, C, 6, 8))


def test_voxel_on_the_optical_axis_samples_the_principal_point(rng):
    F = _features(rng)
    pts = np.array([[5.0, 0.0, 1.5]])                 # on camera 0's axis, behind camera 1's plane
    coords, front = lifting_coords(pts, C2E, K, stride=4)
    np.testing.assert_allclose(coords[0, 0], [3.5, 2.5])
    (vol, count), _ = lift_forward(F, coords, front)
    assert count.tolist() == [1]
    np.testing.assert_allclose(vol[:, 0], F[0, :, 2, 3])


def test_visibility_average_over_the_cameras_that_see_the_voxel(rng):
    F = _features(rng)
    pts = np.array([[5.0, 5.0, 1.5],     # 45 deg left: u = -6 for camera 0, u = 34 > 32 for camera 1
                    [5.0, 0.5, 1.5],     # camera 0 only (u = 12); camera 1 sees it at z = 0.5, far out
                    [-5.0, -5.0, 1.5]])  # behind both cameras
    coords, front = lifting_coords(pts, C2E, K, stride=4)
    (vol, count), _ = lift_forward(F, coords, front)
    assert count.tolist() == [0, 1, 0]
    np.testing.assert_array_equal(vol[:, [0, 2]], 0.0)
    from rwref.nn.bilinear import bilinear_sample_forward
    (s, _), _ = bilinear_sample_forward(F, coords)
    np.testing.assert_allclose(vol[:, 1], s[0, 1])

    # A stereo pair (camera 1 moved 0.4 m to the right of camera 0, both looking along +x)
    # sees the point twice: the volume feature is the mean of the two samples.
    c2e = C2E.copy()
    c2e[1] = C2E[0]
    c2e[1, 1, 3] = -0.4
    coords, front = lifting_coords(np.array([[5.0, -0.2, 1.5]]), c2e, K, stride=4)
    (vol, count), _ = lift_forward(F, coords, front)
    (s, valid), _ = bilinear_sample_forward(F, coords)
    assert count.tolist() == [2] and valid.all()
    np.testing.assert_allclose(vol[:, 0], 0.5 * (s[0, 0] + s[1, 0]))
    # a camera flagged "behind" is left out of the mean
    (vol1, count1), _ = lift_forward(F, coords, np.array([[True], [False]]))
    assert count1.tolist() == [1]
    np.testing.assert_allclose(vol1[:, 0], s[0, 0])


def test_lift_gradcheck(rng):
    F = _features(rng)
    pts = np.stack([rng.uniform(2, 10, 40), rng.uniform(-3, 3, 40), rng.uniform(0, 3, 40)], 1)
    pts = np.vstack([pts, pts[:, [1, 0, 2]]])         # some for camera 1 too
    coords, front = lifting_coords(pts, C2E, K, stride=4)
    (vol, count), _ = lift_forward(F, coords, front)
    assert (count == 0).any() and (count == 1).any()

    def forward(features):
        (v, _), cache = lift_forward(features, coords, front)
        return v, cache

    def backward(dv, cache):
        return lift_backward(dv, cache)

    assert_gradcheck(forward, backward, {"features": F})


def test_lift_input_checks(rng):
    F = _features(rng)
    coords = np.zeros((2, 3, 2))
    with pytest.raises(TypeError, match="in_front"):
        lift_forward(F, coords, np.ones((2, 3)))
    with pytest.raises(ValueError, match="in_front"):
        lift_forward(F, coords, np.ones((1, 3), bool))
