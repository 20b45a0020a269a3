"""rwref.data.table_precision: 8 significant digits, one quaternion sign, and the
generator's geometry equal to the written geometry."""

import json
import math
import os

import numpy as np
import pytest

from rwref.data.nuscenes_tables import NuScenesDB
from rwref.data.table_precision import (as_written_matrix, as_written_pose, round_significant,
                                        table_float, table_quat)
from rwref.data.transforms import quat_from_yaw, quat_to_rotmat, transform_from_quat, transform_to_quat
from rwref.data.synth.rig import LIDAR_TO_EGO, camera_rig

SMOKE = os.path.join(os.path.dirname(__file__), "..", "..", "tiny_data", "smoke")


def test_table_float_by_hand():
    assert table_float(123.456789012) == 123.45679
    assert table_float(0.12278780396897285) == 0.1227878
    assert table_float(-0.6963642403200191) == -0.69636424
    assert table_float(352.3838551) == 352.38386         # the 8th digit rounds up
    assert table_float(352.383855) == 352.38385          # just below the midpoint in binary
    assert table_float(3e-13) == 0.0 and math.copysign(1.0, table_float(-3e-13)) == 1.0
    assert round_significant(0.123456789, 6) == 0.123457
    with pytest.raises(ValueError, match="must be finite"):
        table_float(float("nan"))


def test_one_sign_per_rotation():
    # headings of +pi and -pi are one rotation: one row (w = cos(pi/2) ~ +-6e-17 -> 0)
    assert table_quat(quat_from_yaw(np.pi)) == table_quat(quat_from_yaw(-np.pi)) == [0.0, 0.0, 0.0, 1.0]
    assert table_quat([-0.5, 0.5, -0.5, 0.5]) == [0.5, -0.5, 0.5, -0.5]
    assert table_quat([0.0, -1.0, 0.0, 0.0]) == [0.0, 1.0, 0.0, 0.0]


def test_as_written_pose_is_its_own_round_trip():
    rng = np.random.default_rng(7)
    for _ in range(300):
        T = transform_from_quat(rng.normal(size=4), rng.uniform(-900, 900, 3))
        A = as_written_pose(T)
        assert np.array_equal(as_written_pose(A), A)
        # close to T: rotation entries to ~1e-8, a translation of < 1000 m to 5e-6 m
        assert np.abs(A[:3, :3] - T[:3, :3]).max() < 5e-8
        assert np.abs(A[:3, 3] - T[:3, 3]).max() <= 5e-6
        # and what a writer derives from A is the row A was built from
        q, t = transform_to_quat(A)
        assert np.array_equal(transform_from_quat(table_quat(q), [table_float(v) for v in t]), A)


def test_quarter_turns_have_exact_zeros():
    R = quat_to_rotmat(quat_from_yaw(-np.pi / 2))
    assert np.array_equal(R, [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    # the LiDAR's rotation (from its 8-digit table row) has the same exact zeros
    assert np.array_equal(LIDAR_TO_EGO[:3, :3] == 0, R == 0)
    assert np.abs(LIDAR_TO_EGO[:3, :3] - R).max() < 1e-15


def test_written_rig_is_the_generators_rig():
    """Cameras and LiDAR rebuilt from tiny_data/smoke's tables are bitwise the rig the
    generator rendered with; every ego pose row is its own round trip."""
    if not os.path.isdir(SMOKE):
        pytest.skip("tiny_data/smoke not present")
    db = NuScenesDB(SMOKE)
    rig = {c.name: c for c in camera_rig(64, 36)}
    sample = db.scene_samples(db.scenes[0].token)[0]
    for ch in db.channels_of_sample(sample.token):
        sd = db.sample_data_for(sample.token, ch)
        if ch == "LIDAR_TOP":
            assert np.array_equal(db.sensor_to_ego(sd), LIDAR_TO_EGO)
        else:
            assert np.array_equal(db.sensor_to_ego(sd), rig[ch].cam_to_ego), ch
            assert np.array_equal(db.camera_intrinsic(sd), rig[ch].K), ch
        E = db.ego_to_global(sd)
        assert np.array_equal(as_written_pose(E), E)
    assert np.array_equal(as_written_matrix(rig["CAM_BACK"].K), rig["CAM_BACK"].K)


def test_every_table_float_has_at_most_8_digits():
    if not os.path.isdir(SMOKE):
        pytest.skip("tiny_data/smoke not present")

    def floats(o):
        if isinstance(o, float):
            yield o
        elif isinstance(o, dict):
            for v in o.values():
                yield from floats(v)
        elif isinstance(o, list):
            for v in o:
                yield from floats(v)

    for name in ("ego_pose", "calibrated_sensor", "sample_annotation"):
        with open(os.path.join(SMOKE, "v1.0-mini", name + ".json")) as f:
            values = list(floats(json.load(f)))
        assert values and all(table_float(v) == v for v in values), name
