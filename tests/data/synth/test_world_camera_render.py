"""Camera rendering: image format, depth is camera z, semantics agree with the ray caster."""

import numpy as np
import pytest

from rwref.data.synth.camera_render import render_camera, value_noise
from rwref.data.synth.ego import pose_matrix
from rwref.data.synth.primitives import PrimitiveBuilder
from rwref.data.synth.raycast import cast_rays
from rwref.data.synth.rig import camera_rig, scaled_intrinsics


def _wall_world(x_face=21.7):
    b = PrimitiveBuilder()
    b.default_ground(24, (0.3, 0.3, 0.3), "asphalt")
    b.box((x_face + 0.5, 0.0, 3.0), (0.5, 60.0, 3.0), 0.0, 28, rgb=(0.8, 0.7, 0.6), pattern="facade")
    return b.build()


def test_image_depth_and_semantics_of_a_wall():
    cam = camera_rig(176, 96)[0]                       # CAM_FRONT at x = 1.70, looking along +x
    r = render_camera(cam, np.eye(4), _wall_world())
    assert r.image.shape == (96, 176, 3) and r.image.dtype == np.uint8
    assert r.depth.shape == (96, 176) and r.depth.dtype == np.float32
    assert r.semantics.shape == (96, 176) and r.semantics.dtype == np.uint8
    wall = r.semantics == 15
    assert wall.sum() > 1000
    # Camera z, not the range: every wall pixel is 21.7 - 1.70 = 20 m deep, corners included.
    np.testing.assert_allclose(r.depth[wall], 20.0, atol=1e-4)
    # One pixel by hand: row 85, column 10 looks down at the road.
    K = cam.K
    y = (85 + 0.5 - K[1, 2]) / K[1, 1]
    assert y > 0 and 1.51 / y < 20.0                   # the ray meets the road before the wall
    assert r.semantics[85, 10] == 11
    assert r.depth[85, 10] == pytest.approx(1.51 / y, rel=1e-6)   # camera z = height / y
    # Rows whose ray passes above the 6 m wall see the sky: depth 0, class 17, sky colour.
    top_y = (0 + 0.5 - K[1, 2]) / K[1, 1]
    assert 1.51 - top_y * 20.0 > 6.0
    assert r.semantics[0, 88] == 17 and r.depth[0, 88] == 0.0
    assert r.image[0, 88, 2] > r.image[0, 88, 0]       # bluish
    # Classes look different: the beige facade is warm (R > B), the asphalt grey (R ~ B).
    road = r.semantics == 11
    warmth = r.image[..., 0].astype(int) - r.image[..., 2].astype(int)
    assert warmth[wall].mean() > 10 and abs(warmth[road].mean()) < 4


def test_semantics_agree_with_an_independent_ray_cast(rng):
    b = PrimitiveBuilder()
    b.default_ground(27, (0.3, 0.4, 0.2), "grass")
    b.rect(-100, -4, 100, 4, 24, (0.3, 0.3, 0.3), "asphalt")
    for i in range(40):
        b.box(np.r_[rng.uniform(-30, 30, 2), 1.0], (rng.uniform(0.5, 2.5), 0.9, 1.0),
              rng.uniform(-3, 3), int(rng.choice([17, 23, 9])), i)
        b.sphere(np.r_[rng.uniform(-30, 30, 2), 3.0], rng.uniform(0.5, 2.0), 30)
    prims = b.build()
    T = pose_matrix(1.0, -0.5, 0.3)
    for cam in camera_rig(64, 36):
        r = render_camera(cam, T, prims)
        c2g = T @ cam.cam_to_ego
        ii, jj = rng.integers(0, 36, 20), rng.integers(0, 64, 20)
        d_cam = np.stack([(jj + 0.5 - cam.K[0, 2]) / cam.K[0, 0],
                          (ii + 0.5 - cam.K[1, 2]) / cam.K[1, 1], np.ones(20)], 1)
        d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
        h = cast_rays(np.tile(c2g[:3, 3], (20, 1)), d_cam @ c2g[:3, :3].T, prims, backend="numpy")
        np.testing.assert_array_equal(r.semantics[ii, jj], h.occ)
        np.testing.assert_allclose(r.depth[ii, jj], np.where(h.hit, h.t * d_cam[:, 2], 0.0),
                                   rtol=1e-6, atol=1e-6)


def test_intrinsics_scaling_and_noise():
    K = scaled_intrinsics(1266.4, 816.3, 491.5, 176, 96)
    s = 176 / 1600
    np.testing.assert_allclose(K, [[1266.4 * s, 0, 816.3 * s], [0, 1266.4 * s, 491.5 * s - 3.0],
                                   [0, 0, 1]])
    K = scaled_intrinsics(1266.4, 816.3, 491.5, 64, 36)           # exactly 16:9, no crop
    np.testing.assert_allclose(K[:2, 2], [816.3 * 0.04, 491.5 * 0.04])
    n = value_noise(np.array([[0.1, 0.2, 0.3], [0.11, 0.21, 0.31], [5.0, 5.0, 5.0]]), 1.0)
    assert n[0] == n[1] and 0 <= n.min() and n.max() <= 1
    with pytest.raises(ValueError, match="ego_to_global"):
        render_camera(camera_rig(64, 36)[0], np.eye(3), _wall_world())
