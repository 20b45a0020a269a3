import json
import os
import shutil
from dataclasses import replace

import cv2
import numpy as np
import pytest
from _handmade import handmade_preset

from rwref.data.dataset import TinyDataset, detect_version
from rwref.data.labels2d import labels_for_sample
from rwref.data.nuscenes_tables import NuScenesDB, NuScenesFormatError
from rwref.data.occ3d import downsample_majority, downsample_mask


def _copy(root, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(root, dst, symlinks=True)
    return str(dst)


def test_sample_contents(handmade_root, handmade):
    recs, split = handmade
    ds = TinyDataset(handmade_root, handmade_preset(), "train")
    assert len(ds) == 4 and ds.scene_names == split["train"]
    s = ds[1]
    kf = recs[0].keyframes[1]
    assert s.images.shape == (6, 9, 16, 3) and s.images.dtype == np.uint8
    np.testing.assert_allclose(s.K, np.stack([c.K for c in kf.cameras]))
    np.testing.assert_allclose(s.cam_to_ego, np.stack([c.cam_to_ego for c in kf.cameras]), atol=1e-12)
    np.testing.assert_allclose(s.ego_to_global, kf.ego_to_global, atol=1e-12)
    assert s.depth2d.shape == (6, 9, 16) and s.sem2d.dtype == np.uint8
    np.testing.assert_array_equal(s.occ, downsample_majority(kf.occ_semantics, 4))
    np.testing.assert_array_equal(s.mask_camera, downsample_mask(kf.occ_mask_camera, 4))
    assert s.occ.shape == (50, 50, 4) and s.timestamp_us == kf.timestamp_us
    assert len(TinyDataset(handmade_root, handmade_preset(), "all")) == 8
    assert ds[-1].sample_token == ds[3].sample_token
    with pytest.raises(IndexError):
        ds[4]


def test_resized_images_scale_K_and_labels(handmade_root, handmade):
    recs, _ = handmade
    preset = handmade_preset(hw=(18, 32))
    ds = TinyDataset(handmade_root, preset, "val")
    s = ds[0]
    assert s.images.shape == (6, 18, 32, 3)
    np.testing.assert_allclose(s.K[:, 0, 0], 2 * recs[1].keyframes[0].cameras[0].K[0, 0])
    np.testing.assert_allclose(s.K[:, 1, 2], 2 * recs[1].keyframes[0].cameras[0].K[1, 2])
    # no cache at 18x32: labels are projected at the new size, not resized
    fresh = labels_for_sample(NuScenesDB(handmade_root), s.sample_token, (18, 32))
    np.testing.assert_array_equal(s.depth2d, fresh.depth)
    with pytest.raises(FileNotFoundError, match="labels2d/18x32"):
        TinyDataset(handmade_root, preset, "val", labels2d="cache")[0]


def test_version_detection(handmade_root, tmp_path):
    assert detect_version(handmade_root) == "v1.0-mini"
    root = _copy(handmade_root, tmp_path)
    os.remove(os.path.join(root, "rwref_manifest.json"))
    assert detect_version(root) == "v1.0-mini"
    os.makedirs(os.path.join(root, "v1.0-trainval"))
    with pytest.raises(ValueError, match="exactly one v1.0-"):
        detect_version(root)


def test_wrong_image_size(handmade_root, tmp_path):
    root = _copy(handmade_root, tmp_path)
    ds = TinyDataset(root, handmade_preset(), "train")
    sd = ds.db.sample_data_for(ds.index[0][2].token, "CAM_BACK")
    cv2.imwrite(ds.db.path(sd), np.zeros((10, 16, 3), np.uint8))
    with pytest.raises(ValueError, match="CAM_BACK.*is 10x16.*says 9x16"):
        ds[0]


def test_missing_camera(handmade_root, tmp_path):
    root = _copy(handmade_root, tmp_path)
    path = os.path.join(root, "v1.0-mini", "sample_data.json")
    recs = json.load(open(path))
    db = NuScenesDB(handmade_root)
    first = db.scene_samples(db.scenes[0].token)[0].token
    for r in recs:
        if r["sample_token"] == first and "CAM_FRONT_LEFT" in r["filename"]:
            r["is_key_frame"] = False
    json.dump(recs, open(path, "w"))
    with pytest.raises(NuScenesFormatError, match="no keyframe for channel 'CAM_FRONT_LEFT'"):
        TinyDataset(root, handmade_preset(), "train")[0]


def test_missing_occupancy_labels(handmade_root, tmp_path):
    root = _copy(handmade_root, tmp_path)
    shutil.rmtree(os.path.join(root, "gts", "scene-0001"))
    with pytest.raises(FileNotFoundError, match="Occ3D labels file not found: .*scene-0001"):
        TinyDataset(root, handmade_preset(), "train")[0]


def test_argument_errors(handmade_root):
    with pytest.raises(ValueError, match="split"):
        TinyDataset(handmade_root, handmade_preset(), "test")
    with pytest.raises(ValueError, match="5 cameras"):
        TinyDataset(handmade_root, replace(handmade_preset(), num_cameras=5))
    with pytest.raises(ValueError, match="labels2d"):
        TinyDataset(handmade_root, handmade_preset(), labels2d="maybe")
