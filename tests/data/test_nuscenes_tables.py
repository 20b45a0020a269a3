import json
import os
import shutil

import numpy as np
import pytest

from rwref.data.classes import DEFAULT_MERGE_LUT
from rwref.data.nuscenes_tables import NuScenesDB, NuScenesFormatError
from rwref.data.recording import CAMERA_NAMES


def _copy_tables(src_root, dst):
    """A writable copy of only the table folder (enough for the DB)."""
    shutil.copytree(os.path.join(src_root, "v1.0-mini"), os.path.join(dst, "v1.0-mini"))
    return str(dst)


def _edit(root, table, fn):
    path = os.path.join(root, "v1.0-mini", table + ".json")
    with open(path) as f:
        recs = json.load(f)
    fn(recs)
    with open(path, "w") as f:
        json.dump(recs, f)


def test_loads_and_orders(handmade_root, handmade):
    recs, _ = handmade
    db = NuScenesDB(handmade_root)
    assert [s.name for s in db.scenes] == [r.name for r in recs]
    for scene, rec in zip(db.scenes, recs):
        samples = db.scene_samples(scene.token)
        assert [s.timestamp for s in samples] == [kf.timestamp_us for kf in rec.keyframes]
        for s, kf in zip(samples, rec.keyframes):
            lid = db.sample_data_for(s.token, "LIDAR_TOP")
            np.testing.assert_allclose(db.ego_to_global(lid), kf.ego_to_global, atol=1e-12)
            np.testing.assert_allclose(db.sensor_to_ego(lid), kf.lidar.lidar_to_ego, atol=1e-12)
            for cam in kf.cameras:
                sd = db.sample_data_for(s.token, cam.name)
                assert db.channel_of(sd.token) == cam.name
                np.testing.assert_allclose(db.sensor_to_ego(sd), cam.cam_to_ego, atol=1e-12)
                np.testing.assert_allclose(db.camera_intrinsic(sd), cam.K)
                assert (sd.height, sd.width) == cam.image.shape[:2]
            assert sorted(db.channels_of_sample(s.token)) == sorted(list(CAMERA_NAMES) + ["LIDAR_TOP"])


def test_merge_lut_from_category_names(handmade_root):
    db = NuScenesDB(handmade_root)
    np.testing.assert_array_equal(db.merge_lut(), DEFAULT_MERGE_LUT)
    # 29 = static.other and 30 = vegetation, as in DESIGN.md
    assert db.merge_lut()[29] == 0 and db.merge_lut()[30] == 16


def test_merge_lut_follows_names_not_positions(handmade_root, tmp_path):
    root = _copy_tables(handmade_root, tmp_path)
    _edit(root, "category", lambda recs: recs.reverse())   # file order must not matter
    np.testing.assert_array_equal(NuScenesDB(root).merge_lut(), DEFAULT_MERGE_LUT)


def test_annotations_and_lidarseg(handmade_root):
    db = NuScenesDB(handmade_root)
    s0 = db.scene_samples(db.scenes[0].token)[0]
    cats = sorted(db.category_of(a).name for a in db.sample_annotations(s0.token))
    assert cats == ["movable_object.barrier", "vehicle.car"]   # the pedestrian appears at k=1
    lid = db.sample_data_for(s0.token, "LIDAR_TOP")
    assert db.lidarseg_path(lid.token).endswith(f"lidarseg/v1.0-mini/{lid.token}_lidarseg.bin")


def test_missing_table_file(handmade_root, tmp_path):
    root = _copy_tables(handmade_root, tmp_path)
    os.remove(os.path.join(root, "v1.0-mini", "visibility.json"))
    with pytest.raises(NuScenesFormatError, match="table file not found: .*visibility.json"):
        NuScenesDB(root)


def test_missing_version_folder(tmp_path):
    with pytest.raises(NuScenesFormatError, match="v1.0-trainval"):
        NuScenesDB(tmp_path, "v1.0-trainval")


def test_broken_json(handmade_root, tmp_path):
    root = _copy_tables(handmade_root, tmp_path)
    with open(os.path.join(root, "v1.0-mini", "sample.json"), "w") as f:
        f.write('[{"token": "a",')
    with pytest.raises(NuScenesFormatError, match="sample.json: broken JSON"):
        NuScenesDB(root)


def test_record_missing_field_names_file_and_token(handmade_root, tmp_path):
    root = _copy_tables(handmade_root, tmp_path)
    holder = {}

    def drop(recs):
        holder["token"] = recs[2]["token"]
        del recs[2]["ego_pose_token"]
    _edit(root, "sample_data", drop)
    with pytest.raises(NuScenesFormatError,
                       match=f"sample_data.json: record '{holder['token']}' is missing field.*ego_pose_token"):
        NuScenesDB(root)


def test_unresolved_token(handmade_root, tmp_path):
    root = _copy_tables(handmade_root, tmp_path)
    holder = {}

    def corrupt(recs):
        holder["token"] = recs[0]["token"]
        recs[0]["instance_token"] = "deadbeef"
    _edit(root, "sample_annotation", corrupt)
    with pytest.raises(NuScenesFormatError, match=f"sample_annotation.json: record "
                       f"'{holder['token']}' field 'instance_token' refers to instance token "
                       f"'deadbeef'"):
        NuScenesDB(root)


def test_get_unknown_token(handmade_root):
    db = NuScenesDB(handmade_root)
    with pytest.raises(NuScenesFormatError, match="sample.json: no record with token 'nope'"):
        db.get("sample", "nope")
    with pytest.raises(NuScenesFormatError, match="no keyframe for channel 'CAM_SIDE'"):
        db.sample_data_for(db.tables["sample"][0].token, "CAM_SIDE")


def test_broken_scene_chain(handmade_root, tmp_path):
    root = _copy_tables(handmade_root, tmp_path)
    _edit(root, "scene", lambda recs: recs[0].update(nbr_samples=5))
    db = NuScenesDB(root)
    with pytest.raises(NuScenesFormatError, match="nbr_samples 5 but its chain holds 4"):
        db.scene_samples(db.scenes[0].token)


def test_category_without_index(handmade_root, tmp_path):
    root = _copy_tables(handmade_root, tmp_path)
    _edit(root, "category", lambda recs: [r.pop("index") for r in recs])
    with pytest.raises(NuScenesFormatError, match="no 'index' field"):
        NuScenesDB(root).merge_lut()
