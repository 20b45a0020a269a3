"""The LIDAR_TOP scan: point count, frames, labels, rings."""

import numpy as np
import pytest

from rwref.data.classes import LIDARSEG_CATEGORIES
from rwref.data.synth.ego import pose_matrix
from rwref.data.synth.lidar import MIN_RANGE, scan_lidar
from rwref.data.synth.primitives import PrimitiveBuilder
from rwref.data.synth.rig import LIDAR_MAX_RANGE, LIDAR_TO_EGO, lidar_elevations_deg, lidar_ray_dirs


def _flat_world():
    b = PrimitiveBuilder()
    b.default_ground(24, (0.3, 0.3, 0.3), "asphalt")
    return b


def test_point_count_on_flat_ground_by_hand():
    """Beam e (< 0) reaches the ground at range 1.84 / sin(-e): returns iff that is <= 70 m."""
    B, A = 32, 64
    scan = scan_lidar(np.eye(4), _flat_world().build(), B, A)
    el = np.deg2rad(lidar_elevations_deg(B))
    ranges = np.where(el < 0, 1.84 / np.sin(-np.minimum(el, -1e-9)), np.inf)
    expected_beams = np.flatnonzero((ranges <= LIDAR_MAX_RANGE) & (ranges >= MIN_RANGE))
    assert len(scan.points) == len(expected_beams) * A
    assert scan.points.dtype == np.float32 and scan.points.shape[1] == 5
    assert scan.labels.dtype == np.uint8 and np.all(scan.labels == 24)
    rings = scan.points[:, 4].astype(int)
    assert set(rings.tolist()) == set(expected_beams.tolist())
    # Ground points are on z = 0 in the ego frame, at the expected range from the sensor.
    ego = scan.points[:, :3].astype(np.float64) @ LIDAR_TO_EGO[:3, :3].T + LIDAR_TO_EGO[:3, 3]
    np.testing.assert_allclose(ego[:, 2], 0.0, atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(scan.points[:, :3], axis=1), ranges[rings], rtol=1e-5)
    assert np.all((scan.points[:, 3] >= 0) & (scan.points[:, 3] <= 255))


def test_sensor_frame_is_rotated_like_nuscenes():
    """A wall ahead of the ego (ego +x) appears along the sensor's +y axis."""
    b = _flat_world()
    b.box((20.0, 0.0, 5.0), (0.5, 30.0, 5.0), 0.0, 28)
    scan = scan_lidar(pose_matrix(0, 0, 0), b.build(), 32, 360)
    wall = scan.labels == 28
    assert wall.sum() > 100
    p = scan.points[wall]
    assert np.all(p[:, 1] > 18.0)                      # sensor y = ego forward
    np.testing.assert_allclose(p[:, 1].min(), 19.5 - 0.943, atol=1e-4)
    assert np.all(scan.ego_points[wall, 0] >= 19.5 - 1e-4)


def test_labels_and_instances_from_an_agent():
    b = _flat_world()
    b.box((8.0, 0.0, 0.8), (2.3, 1.0, 0.8), 0.0, 17, inst=5)    # a car ahead
    scan = scan_lidar(np.eye(4), b.build(), 32, 512)
    valid = {i for i, _ in LIDARSEG_CATEGORIES}
    assert set(np.unique(scan.labels).tolist()) <= valid
    on_car = scan.inst == 5
    assert on_car.sum() > 20 and np.all(scan.labels[on_car] == 17)
    assert np.all(scan.inst[scan.labels == 24] == -1)
    # The car hides the ground behind it: no ground return between x = 10.3 and x = 14.
    ground_x = scan.ego_points[scan.labels == 24, 0]
    ground_y = scan.ego_points[scan.labels == 24, 1]
    assert not np.any((ground_x > 10.4) & (ground_x < 14.0) & (np.abs(ground_y) < 0.3))


def test_ray_pattern():
    d, ring = lidar_ray_dirs(32, 1024)
    assert d.shape == (32 * 1024, 3) and ring.max() == 31
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    el = np.rad2deg(np.arcsin(d[:, 2]))
    np.testing.assert_allclose([el.min(), el.max()], [-30.67, 10.67], atol=1e-9)
    assert np.all(np.diff(el[ring == 0]) == 0) and el[ring == 0][0] < el[ring == 1][0]
    with pytest.raises(ValueError, match="beams"):
        lidar_ray_dirs(0, 10)
