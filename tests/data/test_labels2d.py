import importlib.util

import numpy as np
import pytest
from _handmade import camera_to_ego, intrinsics

from rwref.data.labels2d import (NO_LABEL, STATIC_CLASSES, labels_for_sample, load_labels2d,
                                 project_to_camera, scale_intrinsics)
from rwref.data.nuscenes_tables import NuScenesDB
from rwref.data.pointcloud import read_lidar_bin, read_lidarseg_bin
from rwref.data.recording import CAMERA_NAMES
from rwref.data.transforms import apply_transform, compose, invert_transform

HW = (9, 16)
FRONT = camera_to_ego(0.0)      # camera at ego (1.5, 0, 1.5) looking along +x
K = intrinsics(HW)              # fx = fy = 8, cx = 8, cy = 4.5


def _ego(cam_xyz):
    """Ego-frame point of a camera-frame point of FRONT."""
    return apply_transform(FRONT, np.atleast_2d(cam_xyz))


def test_point_straight_ahead_lands_at_principal_point():
    d, s = project_to_camera(_ego([0.0, 0.0, 7.0]), np.array([4], np.uint8), FRONT, K, HW)
    # u = cx = 8.0 -> column 8 (pixel centres at i + 0.5); v = 4.5 -> row 4
    assert d[4, 8] == np.float32(7.0) and s[4, 8] == 4
    assert (d > 0).sum() == 1 and (s != NO_LABEL).sum() == 1


def test_pixel_boundaries_follow_floor():
    # u = fx x / z + cx: x = -0.001 z / 8 puts u just below 8 -> column 7
    pts = _ego([[-0.001 * 10 / 8, 0.0, 10.0], [0.0, 0.0, 10.0]])
    d, _ = project_to_camera(pts, np.array([1, 2], np.uint8), FRONT, K, HW)
    assert d[4, 7] > 0 and d[4, 8] > 0


def test_nearest_point_wins_whatever_the_order():
    far, near = [0.0, 0.0, 9.0], [0.0, 0.0, 3.0]
    for order in ([far, near], [near, far]):
        cls = np.array([16 if p is far else 4 for p in order], np.uint8)
        d, s = project_to_camera(_ego(order), cls, FRONT, K, HW)
        assert d[4, 8] == 3.0 and s[4, 8] == 4   # a "last point wins" splat fails one order


def test_equal_depths_keep_first_point():
    pts = _ego([[0.0, 0.0, 5.0], [0.0, 0.0, 5.0]])
    _, s = project_to_camera(pts, np.array([2, 9], np.uint8), FRONT, K, HW)
    assert s[4, 8] == 2


def test_behind_near_and_outside_are_dropped():
    pts = _ego([[0.0, 0.0, -5.0], [0.0, 0.0, 0.05], [100.0, 0.0, 5.0], [0.0, -40.0, 5.0]])
    d, s = project_to_camera(pts, np.full(4, 3, np.uint8), FRONT, K, HW)
    assert not d.any() and (s == NO_LABEL).all()
    d, s = project_to_camera(np.zeros((0, 3)), np.zeros(0, np.uint8), FRONT, K, HW)
    assert d.shape == HW and not d.any()


def test_scaled_intrinsics_scale_pixel_coordinates():
    K2 = scale_intrinsics(K, HW, (18, 32))
    np.testing.assert_allclose(K2, [[16, 0, 16], [0, 16, 9], [0, 0, 1]])
    p = _ego([1.0, 0.5, 4.0])
    d1, _ = project_to_camera(p, np.array([1], np.uint8), FRONT, K, HW)
    d2, _ = project_to_camera(p, np.array([1], np.uint8), FRONT, K2, (18, 32))
    (r1, c1), (r2, c2) = np.argwhere(d1)[0], np.argwhere(d2)[0]
    # u = 8 * 0.25 + 8 = 10 -> 20 at twice the size; v = 8 * 0.125 + 4.5 = 5.5 -> 11
    assert (r1, c1, r2, c2) == (5, 10, 11, 20)


def test_shape_checks():
    with pytest.raises(ValueError, match="classes"):
        project_to_camera(np.zeros((3, 3)), np.zeros(2, np.uint8), FRONT, K, HW)
    with pytest.raises(ValueError, match="points_ego"):
        project_to_camera(np.zeros((3, 2)), np.zeros(3, np.uint8), FRONT, K, HW)


def _brute_force(db, sample_token, hw):
    """Per-point loop: the obvious (slow) z-buffer, written independently."""
    lut = db.merge_lut()
    lid = db.sample_data_for(sample_token, "LIDAR_TOP")
    pts = read_lidar_bin(db.path(lid))
    raw = read_lidarseg_bin(db.lidarseg_path(lid.token))
    out_d = np.zeros((6, *hw), np.float32)
    out_s = np.full((6, *hw), NO_LABEL, np.uint8)
    for v, ch in enumerate(CAMERA_NAMES):
        sd = db.sample_data_for(sample_token, ch)
        T = compose(invert_transform(db.sensor_to_ego(sd)), invert_transform(db.ego_to_global(sd)),
                    db.ego_to_global(lid), db.sensor_to_ego(lid))
        Kc = scale_intrinsics(db.camera_intrinsic(sd), (sd.height, sd.width), hw)
        for p, r in zip(pts, raw):
            if r in (0, 31):
                continue
            x, y, z = T[:3, :3] @ p[:3].astype(np.float64) + T[:3, 3]
            if z <= 0.1:
                continue
            u, w = Kc[0, 0] * x / z + Kc[0, 2], Kc[1, 1] * y / z + Kc[1, 2]
            col, row = int(np.floor(u)), int(np.floor(w))
            if 0 <= col < hw[1] and 0 <= row < hw[0]:
                if out_d[v, row, col] == 0 or z < out_d[v, row, col]:
                    out_d[v, row, col] = z
                    out_s[v, row, col] = lut[r]
    return out_d, out_s


@pytest.mark.parametrize("hw", [(9, 16), (18, 32)])
def test_sample_labels_match_brute_force(handmade_root, hw):
    db = NuScenesDB(handmade_root)
    tok = db.scene_samples(db.scenes[1].token)[2].token
    lab = labels_for_sample(db, tok, hw)
    d, s = _brute_force(db, tok, hw)
    assert (d > 0).sum() > 30          # the test is not vacuous
    np.testing.assert_allclose(lab.depth, d, rtol=1e-6)
    np.testing.assert_array_equal(lab.semantics, s)
    assert not np.isin(lab.semantics, [17]).any()   # free is never a LiDAR label


def test_cache_equals_on_the_fly(handmade_root):
    db = NuScenesDB(handmade_root)
    for s in db.tables["sample"]:
        cached = load_labels2d(handmade_root, HW, s.token)
        fresh = labels_for_sample(db, s.token)
        np.testing.assert_array_equal(cached.depth, fresh.depth)
        np.testing.assert_array_equal(cached.semantics, fresh.semantics)


def test_aggregation_adds_only_static_points(handmade_root):
    db = NuScenesDB(handmade_root)
    samples = db.scene_samples(db.scenes[0].token)
    for s in (samples[0], samples[2]):      # a scene start (one side) and the middle
        base = labels_for_sample(db, s.token, (18, 32))
        agg = labels_for_sample(db, s.token, (18, 32), aggregate=1)
        had, has = base.depth > 0, agg.depth > 0
        assert has.sum() > had.sum()
        assert np.all(agg.depth[had] <= base.depth[had])             # z-buffer: only nearer
        changed = has & (~had | (agg.semantics != base.semantics))
        assert np.isin(agg.semantics[changed], STATIC_CLASSES).all()


def test_missing_cache_names_file(handmade_root):
    with pytest.raises(FileNotFoundError, match="labels2d/7x7/"):
        load_labels2d(handmade_root, (7, 7), "abc")


def _neighbourhood_agreement(lab, cameras):
    """Fractions of hit pixels where the label agrees with the renderer's dense maps:
    (depth within 5 %, depth inside the 3x3 neighbourhood's range +-2 %, class exact,
    class equal to one of the 3x3 neighbours). A LiDAR point lands anywhere inside a
    pixel while the dense map is sampled at the pixel centre; on the ground at grazing
    angles depth changes by tens of percent across one small pixel, hence the 3x3 test."""
    from scipy.ndimage import maximum_filter, minimum_filter
    n = d5 = d3 = s1 = s3 = 0
    for v, cam in enumerate(cameras):
        m = lab.depth[v] > 0
        D = cam.dense_depth.astype(np.float64)
        lo = minimum_filter(np.where(D > 0, D, np.inf), 3, mode="nearest")[m]
        hi = maximum_filter(D, 3, mode="nearest")[m]
        z = lab.depth[v][m]
        n += int(m.sum())
        d5 += int((np.abs(z - D[m]) <= 0.05 * D[m]).sum())
        d3 += int(((z >= 0.98 * lo) & (z <= 1.02 * hi)).sum())
        S, L = cam.dense_semantics, lab.semantics[v]
        s1 += int((L[m] == S[m]).sum())
        rr, cc = np.nonzero(m)
        ok = np.zeros(rr.shape, bool)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                ok |= S[np.clip(rr + dr, 0, S.shape[0] - 1), np.clip(cc + dc, 0, S.shape[1] - 1)] \
                    == L[rr, cc]
        s3 += int(ok.sum())
    return n, d5 / n, d3 / n, s1 / n, s3 / n


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("rwref.data.synth.generate") is None,
                    reason="the synthetic world (rwref.data.synth.generate) is not there yet")
def test_agrees_with_the_renderers_dense_ground_truth(tmp_path):
    from dataclasses import replace

    from rwref.config import get_preset
    from rwref.data.synth.generate import generate_scene
    from rwref.data.writers import write_dataset
    preset = get_preset("smoke")
    preset = replace(preset, data=replace(preset.data, keyframes_per_scene=2))
    rec = generate_scene(preset, 0, 0)
    db = NuScenesDB(write_dataset([rec], tmp_path / "w"))
    stats = np.zeros(5)
    for s, kf in zip(db.scene_samples(db.scenes[0].token), rec.keyframes):
        n, *fractions = _neighbourhood_agreement(labels_for_sample(db, s.token), kf.cameras)
        stats += [n, *(n * f for f in fractions)]
    hits, (d5, d3, s1, s3) = stats[0], stats[1:] / stats[0]
    assert hits > 2000
    # Measured (smoke, 64 x 36, 2 keyframes, 5523 hits): d5 0.857, d3 0.990, s1 0.930,
    # s3 0.990; at 176 x 96 (tiny): 0.96, 0.99, 0.96, 0.99. The misses are silhouettes and
    # points the LiDAR sees but the camera, about 1 m away, does not (the z-buffer cannot
    # remove an occluded point when the occluder has no point in that pixel). A half-pixel
    # error in the projection convention drops d5 to 0.67, below the bound.
    assert d3 > 0.96 and s3 > 0.96, (d3, s3)
    assert d5 > 0.75 and s1 > 0.85, (d5, s1)
