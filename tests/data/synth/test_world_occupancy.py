"""Voxelising the primitives into the Occ3D grid: hand counts, ground layer, priority, parity."""

import numpy as np
import pytest

from rwref.config import OCC3D_GRID, GridConfig
from rwref.data.synth.ego import pose_matrix
from rwref.data.synth.occupancy import (PRIORITY, ground_layer_index, object_voxel_ranges,
                                        voxelize_numba, voxelize_numpy, voxelize_world)
from rwref.data.synth.primitives import PrimitiveBuilder


def _road_world():
    b = PrimitiveBuilder()
    b.default_ground(27, (0.3, 0.4, 0.2), "grass")
    b.rect(-100, -3, 100, 3, 24, (0.3, 0.3, 0.3), "asphalt")     # a road along x, |y| < 3
    return b


def _axis_count(lo, hi, grid_lo, size, n_vox):
    """Voxels along one axis with a sub-sample (voxel min + 0.25 or 0.75 of a voxel) in [lo, hi]."""
    mins = grid_lo + np.arange(n_vox) * size
    samples = mins[:, None] + np.array([0.25, 0.75]) * size
    return int(((samples >= lo) & (samples <= hi)).any(axis=1).sum())


def test_ground_layer_holds_the_region_labels():
    sem = voxelize_world(_road_world().build(), np.eye(4))
    assert ground_layer_index(OCC3D_GRID) == 2          # z in [-0.2, 0.2]
    layer = sem[:, :, 2]
    y = -40 + (np.arange(200) + 0.5) * 0.4
    assert np.all(layer[:, np.abs(y) < 3] == 11)         # driveable surface
    assert np.all(layer[:, np.abs(y) > 3] == 14)         # terrain
    free = np.delete(np.arange(16), 2)
    assert np.all(sem[:, :, free] == 17)                 # only one ground layer, nothing else


def test_axis_aligned_box_voxel_count_by_hand():
    b = _road_world()
    b.box((3.05, 1.13, 1.0), (1.0, 0.5, 0.8), 0.0, 17)   # x [2.05, 4.05], y [0.63, 1.63], z [0.2, 1.8]
    sem = voxelize_world(b.build(), np.eye(4))
    # Sub-samples sit 0.1 m and 0.3 m above each voxel's lower corner.
    # x: voxels [2.0, 2.4] .. [3.6, 4.0] have one inside (2.1 .. 3.9): 5; [4.0, 4.4] (4.1) does not.
    # y: [0.4, 0.8] (0.7), [0.8, 1.2], [1.2, 1.6]: 3.   z: [0.2, 0.6] .. [1.4, 1.8]: 4.
    assert (_axis_count(2.05, 4.05, -40.0, 0.4, 200), _axis_count(0.63, 1.63, -40.0, 0.4, 200),
            _axis_count(0.2, 1.8, -1.0, 0.4, 16)) == (5, 3, 4)
    assert int((sem == 4).sum()) == 60
    assert np.all(sem[105:110, 101:104, 3:7] == 4)
    # Yawed by 90 degrees it spans x [2.55, 3.55] (3 voxels) and y [0.13, 2.13] (0.3 .. 2.1: 6).
    b = _road_world()
    b.box((3.05, 1.13, 1.0), (1.0, 0.5, 0.8), np.pi / 2, 17)
    sem = voxelize_world(b.build(), np.eye(4))
    assert int((sem == 4).sum()) == (_axis_count(2.55, 3.55, -40, 0.4, 200)
                                     * _axis_count(0.13, 2.13, -40, 0.4, 200) * 4) == 3 * 6 * 4


def test_car_on_the_road_owns_the_ground_layer_and_priorities():
    b = _road_world()
    b.box((0.0, 0.0, 0.75), (2.0, 1.0, 0.75), 0.0, 17)              # a car from z = 0
    b.box((0.0, 0.0, 0.75), (2.0, 1.0, 0.75), 0.0, 28)              # a building on top of it
    sem = voxelize_world(b.build(), np.eye(4))
    assert sem[100, 100, 2] == 4      # car beats road (and beats manmade, whatever the order)
    assert PRIORITY[4] > PRIORITY[15] > PRIORITY[11] > PRIORITY[17]


def test_ego_frame_transform():
    """A box 10 m east of an ego facing north (yaw 90 deg) lies 10 m to its right (-y)."""
    b = _road_world()
    b.cylinder(110.0, 50.0, 0.0, 2.0, 0.3, 30)
    T = pose_matrix(100.0, 50.0, np.pi / 2)
    sem = voxelize_world(b.build(), T)
    idx = np.argwhere(sem == 16)
    centres = -40 + (idx[:, :2] + 0.5) * 0.4
    np.testing.assert_allclose(centres.mean(axis=0), [0.0, -10.0], atol=0.05)


def test_numba_numpy_parity(rng):
    b = _road_world()
    for i in range(30):
        b.box(np.r_[rng.uniform(-45, 45, 2), rng.uniform(0, 4)], rng.uniform(0.1, 4, 3),
              rng.uniform(-3, 3), int(rng.choice([17, 28, 30, 9])), i)
        b.cylinder(*rng.uniform(-45, 45, 2), rng.uniform(-1, 1), rng.uniform(1.5, 7),
                   rng.uniform(0.1, 1.5), int(rng.choice([30, 12])))
        b.sphere(np.r_[rng.uniform(-45, 45, 2), rng.uniform(0, 5)], rng.uniform(0.1, 3), 30)
    prims = b.build()
    grid = GridConfig(voxel_size=0.8)              # 100 x 100 x 8 keeps the twin fast
    T = pose_matrix(3.0, -2.0, 0.4)
    a = voxelize_world(prims, T, grid, backend="numba")
    c = voxelize_world(prims, T, grid, backend="numpy")
    assert a.dtype == np.uint8 and a.shape == (100, 100, 8)
    assert len(np.unique(a)) >= 6
    np.testing.assert_array_equal(a, c)


def test_ranges_and_bad_input():
    boxes = np.array([[0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0], [500.0, 0, 1, 1, 1, 1, 1, 0]])
    r = object_voxel_ranges(boxes, np.zeros((0, 5)), np.zeros((0, 4)), np.array([-40.0, -40, -1]),
                            0.4, np.array([200, 200, 16]))
    np.testing.assert_array_equal(r[0], [97, 97, 2, 102, 102, 7])   # z in [0, 2], z_min -1
    assert r[1, 3] < r[1, 0]                        # outside: empty range
    with pytest.raises(ValueError, match="ego_to_global"):
        voxelize_world(_road_world().build(), np.eye(3))
    assert callable(voxelize_numba) and callable(voxelize_numpy)
