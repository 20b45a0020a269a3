"""generate_scene: every field filled, internally consistent, deterministic, fast enough."""

import time
from dataclasses import replace

import numpy as np
import pytest

from rwref.config import get_preset
from rwref.data.classes import DEFAULT_MERGE_LUT, LIDARSEG_CATEGORIES
from rwref.data.recording import CAMERA_NAMES, SceneRecording
from rwref.data.synth import generate_scene
from rwref.data.synth.ego import plan_ego
from rwref.data.synth.generate import KEYFRAME_DT_US, plan_scene
from rwref.data.synth.layout import TownGeometry
from rwref.data.synth.rig import camera_rig


def _smoke(keyframes):
    p = get_preset("smoke")
    return replace(p, data=replace(p.data, keyframes_per_scene=keyframes))


@pytest.fixture(scope="module")
def scene():
    return generate_scene(_smoke(2), seed=0, scene_index=0)


def test_every_field_is_filled(scene):
    p = _smoke(2)
    assert isinstance(scene, SceneRecording)
    assert scene.name == "scene-0001" and scene.location == "synth-town" and scene.description
    assert len(scene.keyframes) == 2
    assert scene.keyframes[1].timestamp_us - scene.keyframes[0].timestamp_us == KEYFRAME_DT_US
    rig = camera_rig(p.images.width, p.images.height)
    for kf in scene.keyframes:
        T = kf.ego_to_global
        assert T.shape == (4, 4) and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))
        assert [c.name for c in kf.cameras] == list(CAMERA_NAMES)
        for cam, spec in zip(kf.cameras, rig):
            assert cam.image.shape == (36, 64, 3) and cam.image.dtype == np.uint8
            assert cam.dense_depth.shape == (36, 64) and cam.dense_depth.dtype == np.float32
            assert cam.dense_semantics.dtype == np.uint8 and cam.dense_semantics.max() <= 17
            np.testing.assert_array_equal(cam.K, spec.K)
            np.testing.assert_array_equal(cam.cam_to_ego, spec.cam_to_ego)
            assert np.all((cam.dense_depth == 0) == (cam.dense_semantics == 17))
        pts, labels = kf.lidar.points, kf.lidar.labels
        assert pts.dtype == np.float32 and pts.shape[1] == 5 and labels.shape == (len(pts),)
        assert labels.dtype == np.uint8
        assert set(np.unique(labels).tolist()) <= {i for i, _ in LIDARSEG_CATEGORIES}
        assert len(pts) > 0.5 * p.data.lidar_beams * p.data.lidar_azimuth_steps * 0.4
        assert set(np.unique(pts[:, 4]).tolist()) <= set(range(p.data.lidar_beams))
        for name in ("occ_semantics", "occ_mask_lidar", "occ_mask_camera"):
            arr = getattr(kf, name)
            assert arr.shape == (200, 200, 16) and arr.dtype == np.uint8
        assert set(np.unique(kf.occ_mask_lidar).tolist()) == {0, 1}
        assert set(np.unique(kf.occ_mask_camera).tolist()) == {0, 1}
        assert kf.agents and len({a.instance_id for a in kf.agents}) == len(kf.agents)
        for a in kf.agents:
            assert a.center.shape == (3,) and a.size.shape == (3,) and a.velocity.shape == (2,)
            assert a.center[2] == pytest.approx(0.5 * a.size[2])
            assert isinstance(a.num_lidar_pts, int) and a.num_lidar_pts >= 0
        seen = sum(a.num_lidar_pts for a in kf.agents)
        on_agents = np.isin(labels, [2, 9, 11, 12, 13, 14, 16, 17, 18, 21, 22, 23])
        assert 0 < seen <= on_agents.sum()


def test_lidar_labels_agree_with_occupancy(scene):
    """Each point's voxel (ego frame) mostly carries the point's merged class."""
    for kf in scene.keyframes:
        ego = kf.lidar.points[:, :3].astype(np.float64) @ kf.lidar.lidar_to_ego[:3, :3].T \
            + kf.lidar.lidar_to_ego[:3, 3]
        idx = np.floor((ego - [-40.0, -40.0, -1.0]) / 0.4).astype(int)
        inside = np.all((idx >= 0) & (idx < [200, 200, 16]), axis=1)
        occ = kf.occ_semantics[tuple(idx[inside].T)]
        want = DEFAULT_MERGE_LUT[kf.lidar.labels[inside]]
        assert np.mean(occ == want) > 0.9
        assert np.all(kf.occ_mask_lidar[tuple(idx[inside].T)] == 1)   # hit voxels are observed


def test_lidar_projects_onto_the_dense_depth(scene):
    """Label projection (the other helper's job) must agree with the cameras' dense depth."""
    kf = scene.keyframes[0]
    ego = kf.lidar.points[:, :3].astype(np.float64) @ kf.lidar.lidar_to_ego[:3, :3].T \
        + kf.lidar.lidar_to_ego[:3, 3]
    checked, close = 0, 0
    for cam in kf.cameras:
        e2c = np.linalg.inv(cam.cam_to_ego)
        pc = ego @ e2c[:3, :3].T + e2c[:3, 3]
        front = pc[:, 2] > 1.0
        u = cam.K[0, 0] * pc[front, 0] / pc[front, 2] + cam.K[0, 2]
        v = cam.K[1, 1] * pc[front, 1] / pc[front, 2] + cam.K[1, 2]
        ok = (u >= 0) & (u < 64) & (v >= 0) & (v < 36)
        d = cam.dense_depth[v[ok].astype(int), u[ok].astype(int)]
        z = pc[front, 2][ok]
        checked += len(z)
        close += int(np.sum(np.abs(d - z) < 0.1 * z))
    assert checked > 500 and close / checked > 0.8


def test_plan_is_deterministic_and_seed_dependent():
    p = _smoke(14)
    a, b = plan_scene(p, 4, 1), plan_scene(p, 4, 1)
    np.testing.assert_array_equal(a[1].profile.s, b[1].profile.s)
    assert len(a[3]) == len(b[3]) and all(np.array_equal(x.size, y.size) for x, y in zip(a[3], b[3]))
    other = plan_ego(TownGeometry(), np.random.default_rng([5, 1]), a[4])    # another seed
    same = plan_ego(TownGeometry(), np.random.default_rng([4, 1]), a[4])
    np.testing.assert_array_equal(same.profile.s, a[1].profile.s)      # the ego is drawn first
    assert not np.array_equal(a[1].path.at([0.0])[0], other.path.at([0.0])[0])
    with pytest.raises(ValueError, match=">= 0"):
        plan_scene(p, -1, 0)
    with pytest.raises(TypeError, match="integers"):
        plan_scene(p, 1.5, 0)


@pytest.mark.slow
def test_generation_is_deterministic(scene):
    # One keyframe only: it must equal the first keyframe of the 2-keyframe scene (prefix rule).
    again = generate_scene(_smoke(1), seed=0, scene_index=0)
    other = generate_scene(_smoke(1), seed=1, scene_index=0)
    for k0, k1, k2 in zip(scene.keyframes, again.keyframes, other.keyframes):
        np.testing.assert_array_equal(k0.ego_to_global, k1.ego_to_global)
        for c0, c1 in zip(k0.cameras, k1.cameras):
            np.testing.assert_array_equal(c0.image, c1.image)
            np.testing.assert_array_equal(c0.dense_depth, c1.dense_depth)
        np.testing.assert_array_equal(k0.lidar.points, k1.lidar.points)
        np.testing.assert_array_equal(k0.lidar.labels, k1.lidar.labels)
        np.testing.assert_array_equal(k0.occ_semantics, k1.occ_semantics)
        np.testing.assert_array_equal(k0.occ_mask_camera, k1.occ_mask_camera)
        np.testing.assert_array_equal(k0.occ_mask_lidar, k1.occ_mask_lidar)
        assert [a.instance_id for a in k0.agents] == [a.instance_id for a in k1.agents]
        assert not np.array_equal(k0.ego_to_global, k2.ego_to_global)
        assert not np.array_equal(k0.cameras[0].image, k2.cameras[0].image)


@pytest.mark.slow
def test_smoke_scene_generates_fast(scene):
    # (the ``scene`` fixture has compiled / loaded the kernels already.) CPU seconds of all
    # threads, not wall time: never less than the wall time on an idle machine, and not
    # inflated when other jobs share the cores.
    t0 = time.process_time()
    rec = generate_scene(get_preset("smoke"), seed=0, scene_index=1)
    assert time.process_time() - t0 < 20.0
    assert len(rec.keyframes) == get_preset("smoke").data.keyframes_per_scene
    assert rec.name == "scene-0002"
