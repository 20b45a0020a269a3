"""Geometry of Img2Occ: voxel centres, viewmats, projections, frustum, network input."""

import numpy as np
import pytest

from rwref.config import GridConfig, get_preset
from rwref.img2occ.geometry import (gaussian_frustum, image_tensor, lifting_coords,
                                    positional_channels, project_points,
                                    viewmats_from_cam_to_ego, voxel_centres)

# A camera at (1, 0, 1.5) looking along ego +x: OpenCV x (right) = -y_ego, y (down) = -z_ego.
C2E = np.array([[[0.0, 0, 1, 1], [-1, 0, 0, 0], [0, -1, 0, 1.5], [0, 0, 0, 1]]])
K = np.array([[[100.0, 0, 32], [0, 100, 18], [0, 0, 1]]])


def test_voxel_centres_follow_the_occ3d_convention():
    c = voxel_centres(get_preset("smoke").grid)
    assert c.shape == (50, 50, 4, 3)
    np.testing.assert_allclose(c[0, 0, 0], [-40 + 0.8, -40 + 0.8, -1 + 0.8])
    np.testing.assert_allclose(c[-1, -1, -1], [40 - 0.8, 40 - 0.8, 5.4 - 0.8])
    np.testing.assert_allclose(c[3, 0, 0, 0] - c[2, 0, 0, 0], 1.6)      # [x, y, z] indexing


def test_viewmat_inverts_cam_to_ego():
    E = viewmats_from_cam_to_ego(C2E)
    np.testing.assert_allclose(E[0] @ C2E[0], np.eye(4), atol=1e-12)


def test_projection_hand_case():
    pts = np.array([[11.0, 0.0, 1.5],     # 10 m ahead on the optical axis
                    [11.0, -1.0, 1.5],    # 1 m to the right -> u = cx + fx * 0.1
                    [11.0, 0.0, 0.5],     # 1 m lower -> v = cy + fy * 0.1
                    [-5.0, 0.0, 1.5]])    # behind the camera
    uv, z = project_points(pts, C2E, K)
    np.testing.assert_allclose(z[0, :3], 10.0)
    np.testing.assert_allclose(uv[0, 0], [32, 18])
    np.testing.assert_allclose(uv[0, 1], [42, 18])
    np.testing.assert_allclose(uv[0, 2], [32, 28])
    assert z[0, 3] < 0 and uv[0, 3, 0] < -1e8
    coords, front, zz = lifting_coords(pts, C2E, K, stride=4)
    np.testing.assert_allclose(coords[0, 0], [8, 4.5])
    assert front[0].tolist() == [True, True, True, False]
    np.testing.assert_allclose(zz, z)


def test_frustum_keeps_near_and_margin_out():
    pts = np.array([[11.0, 0, 1.5], [1.5, 0, 1.5], [11.0, -4.0, 1.5], [11.0, -3.5, 1.5]])
    # 0.5 m ahead is inside the 1 m near plane; u = 32 + 100 * 0.4 = 72 is beyond
    # W + 10 % = 70.4, u = 67 is within the margin.
    fr = gaussian_frustum(pts, C2E, K, (36, 64))
    assert fr[0].tolist() == [True, False, False, True]


def test_positional_channels():
    grid = GridConfig((-2.0, -2.0, 0.0), (2.0, 2.0, 2.0), 1.0)
    seen = np.zeros(grid.shape)
    seen[0, 0, 0] = 0.5
    pos = positional_channels(grid, seen)
    assert pos.shape == (5, 4, 4, 2)
    np.testing.assert_allclose(pos[:, 0, 0, 0], [-0.75, -0.75, -0.5, np.hypot(1.5, 1.5) / 2, 0.5])


def test_image_tensor_and_its_checks():
    img = np.zeros((2, 4, 8, 3), np.uint8)
    img[1, 2, 3] = [255, 0, 51]
    x = image_tensor(img)
    assert x.shape == (2, 5, 4, 8) and x.dtype == np.float32
    np.testing.assert_allclose(x[1, :3, 2, 3], [2.0, -2.0, -1.2], rtol=1e-6)
    np.testing.assert_allclose(x[0, 3, 0], (2 * (np.arange(8) + 0.5) / 8 - 1))
    np.testing.assert_allclose(x[0, 4, :, 0], (2 * (np.arange(4) + 0.5) / 4 - 1))
    with pytest.raises(TypeError, match="uint8"):
        image_tensor(img.astype(np.float32))
    with pytest.raises(ValueError, match="images"):
        image_tensor(img[..., :2])
