import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rwref.data.transforms import (apply_transform, check_rigid, compose, invert_transform,
                                   make_transform, quat_from_yaw, quat_to_rotmat, rotmat_to_quat,
                                   transform_from_quat, transform_to_quat, yaw_from_quat)


def _random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_yaw_90_maps_x_to_y():
    R = quat_to_rotmat(quat_from_yaw(np.pi / 2))
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(R @ [0, 1, 0], [-1, 0, 0], atol=1e-15)


def test_rotation_about_x_by_hand():
    # 90 deg about x: (w, x, y, z) = (cos 45, sin 45, 0, 0); y -> z
    q = [np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0]
    np.testing.assert_allclose(quat_to_rotmat(q) @ [0, 1, 0], [0, 0, 1], atol=1e-15)


def test_quaternion_is_normalised_inside():
    np.testing.assert_allclose(quat_to_rotmat([2.0, 0, 0, 0]), np.eye(3))
    np.testing.assert_allclose(quat_to_rotmat(3 * quat_from_yaw(0.7)),
                               quat_to_rotmat(quat_from_yaw(0.7)), atol=1e-15)


def test_matches_scipy_scalar_first_and_shows_the_order_trap(rng):
    q = _random_quats(rng, 20)
    ours = quat_to_rotmat(q)
    # scipy wants (x, y, z, w) by default: reorder to compare
    np.testing.assert_allclose(ours, Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix(), atol=1e-12)
    # feeding (w, x, y, z) unchanged is the trap: a different rotation
    assert not np.allclose(ours, Rotation.from_quat(q).as_matrix(), atol=1e-3)


def test_batched_shape(rng):
    q = _random_quats(rng, 6).reshape(2, 3, 4)
    R = quat_to_rotmat(q)
    assert R.shape == (2, 3, 3, 3)
    np.testing.assert_allclose(R[1, 2], quat_to_rotmat(q[1, 2]))


def test_rotmat_quat_roundtrip_and_canonical_sign(rng):
    for q in _random_quats(rng, 50):
        back = rotmat_to_quat(quat_to_rotmat(q))
        assert back[0] >= 0
        np.testing.assert_allclose(back, q if q[0] >= 0 else -q, atol=1e-12)


def test_rotmat_to_quat_at_180_degrees():
    for axis in np.eye(3):
        R = Rotation.from_rotvec(np.pi * axis).as_matrix()
        q = rotmat_to_quat(R)
        np.testing.assert_allclose(quat_to_rotmat(q), R, atol=1e-12)
        np.testing.assert_allclose(np.abs(q[1:]), axis, atol=1e-12)


def test_yaw_from_quat(rng):
    for yaw in rng.uniform(-np.pi + 1e-6, np.pi, size=20):
        assert yaw_from_quat(quat_from_yaw(yaw)) == pytest.approx(yaw, abs=1e-12)
    # a pitched camera: yaw is still the heading of the rotated x axis in the ground plane
    q = Rotation.from_euler("ZYX", [0.4, 0.2, 0.0]).as_quat()[[3, 0, 1, 2]]
    assert yaw_from_quat(q) == pytest.approx(0.4, abs=1e-12)


def test_invert_compose_apply(rng):
    A = transform_from_quat(_random_quats(rng, 1)[0], rng.normal(size=3))
    B = transform_from_quat(_random_quats(rng, 1)[0], rng.normal(size=3))
    np.testing.assert_allclose(compose(A, invert_transform(A)), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(invert_transform(A), np.linalg.inv(A), atol=1e-12)
    p = rng.normal(size=(5, 3))
    # compose(A, B) applies B first
    np.testing.assert_allclose(apply_transform(compose(A, B), p),
                               apply_transform(A, apply_transform(B, p)), atol=1e-12)
    assert not np.allclose(apply_transform(compose(B, A), p), apply_transform(compose(A, B), p))
    # extra columns (intensity, ring) are ignored
    p5 = np.concatenate([p, np.ones((5, 2))], axis=1)
    np.testing.assert_allclose(apply_transform(A, p5), apply_transform(A, p))


def test_transform_to_quat_roundtrip(rng):
    q, t = _random_quats(rng, 1)[0], rng.normal(size=3)
    q2, t2 = transform_to_quat(transform_from_quat(q, t))
    np.testing.assert_allclose(np.abs(q2 @ q), 1.0, atol=1e-12)
    np.testing.assert_allclose(t2, t)


def test_bad_inputs():
    with pytest.raises(ValueError, match="zero-length"):
        quat_to_rotmat([0.0, 0, 0, 0])
    with pytest.raises(ValueError, match="q"):
        quat_to_rotmat([1.0, 0, 0])
    with pytest.raises(ValueError, match="non-finite"):
        quat_to_rotmat([np.nan, 0, 0, 1.0])
    scaled = make_transform(2 * np.eye(3), [0, 0, 0])
    with pytest.raises(ValueError, match="not a rotation"):
        check_rigid("T", scaled)
    with pytest.raises(ValueError, match="not a rotation"):
        invert_transform(scaled)
    with pytest.raises(ValueError, match="not a rotation"):
        rotmat_to_quat(np.diag([1.0, 1.0, -1.0]))
    bad_row = np.eye(4)
    bad_row[3, 0] = 1
    with pytest.raises(ValueError, match="last row"):
        check_rigid("T", bad_row)
    with pytest.raises(ValueError, match="points"):
        apply_transform(np.eye(4), np.zeros((4, 2)))
