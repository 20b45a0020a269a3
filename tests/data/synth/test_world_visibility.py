"""3D DDA traversal and the Occ3D visibility masks."""

import numpy as np
import pytest

from rwref.config import OCC3D_GRID, GridConfig
from rwref.data.synth.occupancy import voxelize_world
from rwref.data.synth.primitives import PrimitiveBuilder
from rwref.data.synth.rig import camera_rig
from rwref.data.synth.visibility import (camera_mask, camera_mask_rays, dda_mark_numba,
                                         dda_mark_numpy, lidar_mask, mask_from_rays)

SMALL = GridConfig(range_min=(-4.0, -4.0, -1.0), range_max=(4.0, 4.0, 1.0), voxel_size=1.0)  # 8x8x2


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_ray_along_x_marks_one_row_up_to_its_end(backend):
    free = np.zeros(SMALL.shape, dtype=bool)
    # From the centre of voxel (4, 4, 1) along +x, ending at x = 2.5 (inside voxel 6).
    m = mask_from_rays(np.array([[0.5, 0.5, 0.5]]), np.array([[1.0, 0.0, 0.0]]), 2.0, free, False,
                       SMALL, backend)
    assert m.dtype == np.uint8
    assert sorted(map(tuple, np.argwhere(m))) == [(4, 4, 1), (5, 4, 1), (6, 4, 1)]
    # Without an end it runs to the grid's edge; an occupied voxel stops it (and is marked).
    m = mask_from_rays(np.array([[0.5, 0.5, 0.5]]), np.array([[1.0, 0.0, 0.0]]), np.inf, free, True,
                       SMALL, backend)
    assert m[4:, 4, 1].tolist() == [1, 1, 1, 1] and m.sum() == 4
    occupied = free.copy()
    occupied[6, 4, 1] = True
    m = mask_from_rays(np.array([[0.5, 0.5, 0.5]]), np.array([[1.0, 0.0, 0.0]]), np.inf, occupied,
                       True, SMALL, backend)
    assert m[:, 4, 1].tolist() == [0, 0, 0, 0, 1, 1, 1, 0]
    # A ray from outside enters the grid; a diagonal one steps through x and y in turn.
    d = np.array([[1.0, 1.0, 0.0]]) / np.sqrt(2)
    m = mask_from_rays(np.array([[-5.5, -5.0, 0.5]]), d, np.inf, free, False, SMALL, backend)
    # The line y = x + 0.5 enters at (-4, -3.5); over cell column i it covers y rows i and i+1.
    cells = set((int(i), int(j)) for i, j in np.argwhere(m)[:, :2])
    assert cells == {(i, i) for i in range(8)} | {(i, i + 1) for i in range(7)}


def test_dda_parity(rng):
    shape = np.array([12, 10, 6])
    occupied = rng.random(tuple(shape)) < 0.05
    origins = rng.uniform([-6, -5, -1], [6, 5, 2], size=(400, 3))
    dirs = rng.normal(size=(400, 3))
    dirs[:20, 2] = 0.0                           # some rays parallel to a plane
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    t_end = np.where(rng.random(400) < 0.5, rng.uniform(0, 8, 400), np.inf)
    for stop in (False, True):
        args = (origins, dirs, t_end, stop, occupied, np.array([-6.0, -5.0, -1.0]), 1.0, shape)
        a, b = dda_mark_numba(*args), dda_mark_numpy(*args)
        assert a.sum() > 100
        np.testing.assert_array_equal(a, b)


def _box_world():
    b = PrimitiveBuilder()
    b.default_ground(24, (0.3, 0.3, 0.3), "asphalt")
    b.box((15.0, 0.0, 3.0), (3.0, 3.0, 3.0), 0.0, 28)       # a 6 m cube ahead of the ego
    return b.build()


def test_masks_are_binary_and_the_inside_and_shadow_are_unseen():
    prims = _box_world()
    sem = voxelize_world(prims, np.eye(4))
    rig = camera_rig(64, 36)
    m_cam = camera_mask(rig, sem, max_step_deg=0.7)      # coarser than the default, for speed
    assert m_cam.dtype == np.uint8 and set(np.unique(m_cam)) <= {0, 1}
    # voxel index of x: (x + 40) / 0.4; the cube spans x 12..18, y -3..3, z 0..6 (clipped 5.4).
    ix = lambda x: int((x + 40) / 0.4)              # noqa: E731
    iy = lambda y: int((y + 40) / 0.4)              # noqa: E731
    iz = lambda z: int((z + 1) / 0.4)               # noqa: E731
    inside = m_cam[ix(12.6):ix(17.4), iy(-2.4):iy(2.4), iz(0.6):iz(4.6)]
    assert inside.size > 0 and inside.sum() == 0                  # the cube's interior
    behind = m_cam[ix(19):ix(39), iy(-1):iy(1), iz(0.3):iz(2.5)]
    assert behind.sum() == 0                                       # its shadow
    front = m_cam[ix(11.6), iy(-1):iy(1), iz(0.3):iz(2.5)]
    assert front.all()                                              # its visible face
    # Below the ground layer nothing is visible; the ground layer itself is (near the ego).
    # CAM_FRONT (1.51 m up, 17.9 degrees of view below the axis) sees the road from x ~ 6.4 m.
    assert m_cam[:, :, :2].sum() == 0 and m_cam[ix(7):ix(11), iy(-1):iy(1), 2].all()


@pytest.mark.slow
def test_camera_mask_stays_inside_the_camera_frustums():
    prims = _box_world()
    sem = voxelize_world(prims, np.eye(4))
    rig = camera_rig(64, 36)
    m_cam = camera_mask(rig, sem, max_step_deg=0.7)
    centres = np.argwhere(m_cam) * 0.4 + np.array([-40, -40, -1]) + 0.2
    inside_any = np.zeros(len(centres), dtype=bool)
    for cam in rig:
        ego_to_cam = np.linalg.inv(cam.cam_to_ego)
        pc = centres @ ego_to_cam[:3, :3].T + ego_to_cam[:3, 3]
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = cam.K[0, 0] * pc[:, 0] / z + cam.K[0, 2]
            v = cam.K[1, 1] * pc[:, 1] / z + cam.K[1, 2]
        # A voxel is reached if some ray passes through it: its centre projects within
        # half a voxel's angular size of the image (a generous margin near the camera).
        slack = 0.4 * cam.K[0, 0] / np.maximum(z, 0.4)
        inside_any |= (z > 0) & (u > -slack) & (u < cam.width + slack) & (v > -slack) \
            & (v < cam.height + slack)
        # Within a metre of a camera, a voxel's centre may lie behind the image plane while
        # a corner of it is in view: the test is only meaningful further out.
        inside_any |= np.linalg.norm(centres - cam.cam_to_ego[:3, 3], axis=1) < 1.0
    assert inside_any.all()
    assert m_cam.sum() > 0.2 * m_cam.size


def test_lidar_mask_only_uses_returned_rays():
    sem = voxelize_world(_box_world(), np.eye(4))
    origin = np.array([0.94, 0.0, 1.84])
    dirs = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    t = np.array([12.1 - 0.94, np.inf])          # the first returns from x = 12.1; the second: sky
    m = lidar_mask(origin, dirs, t, sem)
    marked = np.argwhere(m)
    # One row at y index 100 (y in [0, 0.4)), z index 7 (z in [1.8, 2.2)), from the sensor's
    # voxel (x index 102) to the return's (x index 130); nothing from the sky ray.
    assert np.all(marked[:, 1] == 100) and np.all(marked[:, 2] == 7)
    assert marked[:, 0].tolist() == list(range(102, 131))


@pytest.mark.slow
def test_camera_mask_has_no_holes_in_the_ground():
    """Pixel rays would leave gaps on the ground at grazing angles; the mask fan must not."""
    b = PrimitiveBuilder()
    b.default_ground(24, (0.3, 0.3, 0.3), "asphalt")
    sem = voxelize_world(b.build(), np.eye(4))
    rig = camera_rig(64, 36)
    m = camera_mask(rig, sem)
    layer = m[:, :, 2]
    xy = -40 + (np.argwhere(np.ones((200, 200))) + 0.5) * 0.4
    seen_by_some = np.zeros(len(xy), dtype=bool)
    for cam in rig:        # ground-voxel centres that project well inside an image
        e2c = np.linalg.inv(cam.cam_to_ego)
        p = np.c_[xy, np.zeros(len(xy))] @ e2c[:3, :3].T + e2c[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = cam.K[0, 0] * p[:, 0] / p[:, 2] + cam.K[0, 2]
            v = cam.K[1, 1] * p[:, 1] / p[:, 2] + cam.K[1, 2]
        seen_by_some |= (p[:, 2] > 0.5) & (u > 1) & (u < cam.width - 1) & (v > 1) & (v < cam.height - 1)
    assert seen_by_some.sum() > 20000
    assert layer.ravel()[seen_by_some].all()
    # Above the ground, free space is seen up to the grid's top (nothing blocks it).
    assert m[:, :, 3:].sum() > 0.3 * m[:, :, 3:].size


def test_mask_rays_density_and_bad_input():
    origins, dirs = camera_mask_rays(camera_rig(64, 36), max_step_deg=0.35)
    cam_front = camera_rig(64, 36)[0]
    front = dirs[np.all(origins == cam_front.cam_to_ego[:3, 3], axis=1)]
    az = np.unique(np.round(np.arctan2(front[:, 1], front[:, 0]), 9))
    assert np.rad2deg(np.diff(az).max()) <= 0.35 + 1e-6
    assert origins.shape == dirs.shape
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0)
    with pytest.raises(ValueError, match="occupied"):
        mask_from_rays(origins[:1], dirs[:1], np.inf, np.zeros((3, 3, 3), bool), True, OCC3D_GRID)
