import hashlib
import json
import os

import numpy as np
import pytest
from _handmade import TABLE_HEADING_ATOL, make_recordings

import rwref.data.writers as writers
from rwref.data.dataset import read_image
from rwref.data.nuscenes_tables import NuScenesDB
from rwref.data.occ3d import read_annotations, read_labels_npz
from rwref.data.pointcloud import read_labelled_points
from rwref.data.transforms import yaw_from_quat
from rwref.data.writers import token, write_dataset

TABLES = ["attribute", "calibrated_sensor", "category", "ego_pose", "instance", "lidarseg", "log",
          "map", "sample", "sample_annotation", "sample_data", "scene", "sensor", "visibility"]


def _digests(root):
    out = {}
    for dirpath, _, files in os.walk(root):
        for fn in files:
            p = os.path.join(dirpath, fn)
            with open(p, "rb") as f:
                out[os.path.relpath(p, root)] = hashlib.sha256(f.read()).hexdigest()
    return out


def test_layout(handmade_root):
    assert sorted(f[:-5] for f in os.listdir(os.path.join(handmade_root, "v1.0-mini"))) == TABLES
    for d in ("samples", "lidarseg", "maps", "gts", "labels2d"):
        assert os.path.isdir(os.path.join(handmade_root, d))
    assert os.path.islink(os.path.join(handmade_root, "imgs"))
    assert not [f for f in os.listdir(os.path.dirname(handmade_root)) if ".tmp-" in f]
    # JSON has sorted keys (a cheap proof of the canonical dump)
    text = open(os.path.join(handmade_root, "v1.0-mini", "scene.json")).read()
    rec = json.loads(text)[0]
    assert list(rec) == sorted(rec)


def test_roundtrip_sensor_data(handmade_root, handmade):
    recs, _ = handmade
    db = NuScenesDB(handmade_root)
    for scene, rec in zip(db.scenes, recs):
        for s, kf in zip(db.scene_samples(scene.token), rec.keyframes):
            lid = db.sample_data_for(s.token, "LIDAR_TOP")
            pts, labels = read_labelled_points(db.path(lid), db.lidarseg_path(lid.token))
            np.testing.assert_array_equal(pts, kf.lidar.points)
            np.testing.assert_array_equal(labels, kf.lidar.labels)
            for cam in kf.cameras:
                sd = db.sample_data_for(s.token, cam.name)
                assert sd.filename.startswith(f"samples/{cam.name}/synth-{rec.name}__{cam.name}__")
                img = read_image(db.path(sd), (sd.height, sd.width))
                # JPEG is lossy: close, not equal; the RGB order must survive (BGR would be far off)
                err = np.abs(img.astype(int) - cam.image.astype(int)).mean()
                assert err < 12, err
                assert np.abs(img[..., ::-1].astype(int) - cam.image.astype(int)).mean() > 2 * err


def test_roundtrip_boxes(handmade_root, handmade):
    recs, _ = handmade
    db = NuScenesDB(handmade_root)
    scene, rec = db.scenes[0], recs[0]
    samples = db.scene_samples(scene.token)
    for s, kf in zip(samples, rec.keyframes):
        anns = {db.get("instance", a.instance_token).token: a for a in db.sample_annotations(s.token)}
        assert len(anns) == len(kf.agents)
        for ag in kf.agents:
            a = anns[token("instance", rec.name, ag.instance_id)]
            np.testing.assert_allclose(a.translation, ag.center)
            np.testing.assert_allclose(a.size, ag.size)
            assert yaw_from_quat(a.rotation) == pytest.approx(ag.yaw, abs=TABLE_HEADING_ATOL)
            assert a.num_lidar_pts == ag.num_lidar_pts
            assert db.category_of(a).name == ag.category
            names = [db.get("attribute", t).name for t in a.attribute_tokens]
            expected = {"vehicle.car": ["vehicle.moving"], "human.pedestrian.adult":
                        ["pedestrian.standing"], "movable_object.barrier": []}[ag.category]
            assert names == expected
    # the pedestrian (id 7) appears from keyframe 1: a 3-long chain with empty ends
    inst = db.get("instance", token("instance", rec.name, 7))
    chain, tok = [], inst.first_annotation_token
    while tok:
        chain.append(tok)
        tok = db.get("sample_annotation", tok).next
    assert len(chain) == inst.nbr_annotations == 3 and chain[-1] == inst.last_annotation_token
    assert db.get("sample_annotation", chain[0]).prev == ""
    assert db.get("sample_annotation", chain[0]).sample_token == samples[1].token


def test_roundtrip_occ3d(handmade_root, handmade):
    recs, split = handmade
    ann = read_annotations(os.path.join(handmade_root, "annotations.json"))
    assert ann["train_split"] == split["train"] and ann["val_split"] == split["val"]
    db = NuScenesDB(handmade_root)
    for scene, rec in zip(db.scenes, recs):
        samples = db.scene_samples(scene.token)
        infos = ann["scene_infos"][rec.name]
        assert list(infos) == [s.token for s in samples]          # time order
        for s, kf in zip(samples, rec.keyframes):
            info = infos[s.token]
            assert info["gt_path"] == f"gts/{rec.name}/{s.token}/labels.npz"
            assert info["timestamp"] == str(kf.timestamp_us)
            lab = read_labels_npz(os.path.join(handmade_root, info["gt_path"]))
            np.testing.assert_array_equal(lab.semantics, kf.occ_semantics)
            np.testing.assert_array_equal(lab.mask_camera, kf.occ_mask_camera)
            np.testing.assert_array_equal(lab.mask_lidar, kf.occ_mask_lidar)
            cam = info["camera_sensor"]["CAM_FRONT"]
            np.testing.assert_allclose(cam["intrinsics"], kf.cameras[0].K)
            assert os.path.isfile(os.path.join(handmade_root, "imgs", cam["img_path"]))
            assert [info["prev"], info["next"]] == [s.prev, s.next]


def test_byte_identical_rewrite(handmade_root, handmade, tmp_path):
    recs, split = handmade
    again = write_dataset(recs, tmp_path / "again", split=split, labels2d_hw=[(9, 16)],
                          source={"kind": "handmade"})
    assert _digests(again) == _digests(handmade_root)


def test_refuses_existing_and_overwrites_atomically(tmp_path):
    recs = make_recordings(seed=1, n_scenes=1, n_keyframes=2)
    out = tmp_path / "ds"
    write_dataset(recs, out)
    with pytest.raises(FileExistsError, match="exists"):
        write_dataset(recs, out)
    recs2 = make_recordings(seed=2, n_scenes=1, n_keyframes=3)
    write_dataset(recs2, out, overwrite=True)
    assert len(NuScenesDB(out).tables["sample"]) == 3
    assert sorted(os.listdir(tmp_path)) == ["ds"]


def test_crash_leaves_nothing(tmp_path, monkeypatch):
    recs = make_recordings(seed=1, n_scenes=2, n_keyframes=2)
    calls = []

    def boom(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("disk full")
        return real(*a, **k)
    real = writers.write_labels_npz
    monkeypatch.setattr(writers, "write_labels_npz", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        write_dataset(recs, tmp_path / "ds")
    assert os.listdir(tmp_path) == []
    # an existing data set survives a failed overwrite untouched
    monkeypatch.setattr(writers, "write_labels_npz", real)
    write_dataset(recs, tmp_path / "ds")
    before = _digests(tmp_path / "ds")
    calls.clear()
    monkeypatch.setattr(writers, "write_labels_npz", boom)
    with pytest.raises(RuntimeError):
        write_dataset(make_recordings(seed=5, n_scenes=2, n_keyframes=2), tmp_path / "ds",
                      overwrite=True)
    assert _digests(tmp_path / "ds") == before and os.listdir(tmp_path) == ["ds"]


def test_split_and_recording_errors(tmp_path):
    recs = make_recordings(seed=1, n_scenes=2, n_keyframes=2)
    with pytest.raises(ValueError, match=r"in none of train, val and test"):
        write_dataset(recs, tmp_path / "a", split={"train": [recs[0].name]})
    with pytest.raises(ValueError, match=r"scenes \['scene-9999'\] are not among"):
        write_dataset(recs, tmp_path / "a", split={"train": [r.name for r in recs],
                                                   "val": ["scene-9999"]})
    with pytest.raises(ValueError, match="appears twice"):
        write_dataset([recs[0], recs[0]], tmp_path / "a")
    recs[1].keyframes[1].cameras = recs[1].keyframes[1].cameras[:5]
    with pytest.raises(ValueError, match="scene-0002.*keyframe 1: cameras must be"):
        write_dataset(recs, tmp_path / "a")
    recs[1].keyframes[1].cameras = recs[0].keyframes[0].cameras
    recs[1].keyframes[0].lidar.labels = recs[1].keyframes[0].lidar.labels[:-1]
    with pytest.raises(ValueError, match="keyframe 0 lidar labels"):
        write_dataset(recs, tmp_path / "a")
    assert os.listdir(tmp_path) == []
