import copy
import hashlib
import json

import numpy as np
import pytest

from rwref.config import get_preset
from rwref.data.occ3d import (default_min_occupied, downsample_majority, downsample_mask,
                              labels_at_preset, read_annotations, read_labels_npz,
                              validate_annotations, write_labels_npz, Occ3DLabels)

SHAPE = (200, 200, 16)
FREE = 17


def _labels(rng):
    return (rng.integers(0, 18, SHAPE, dtype=np.uint8), rng.integers(0, 2, SHAPE, dtype=np.uint8),
            rng.integers(0, 2, SHAPE, dtype=np.uint8))


def test_labels_roundtrip_and_deterministic_bytes(tmp_path, rng):
    sem, ml, mc = _labels(rng)
    write_labels_npz(tmp_path / "a" / "labels.npz", sem, ml, mc)
    write_labels_npz(tmp_path / "b" / "labels.npz", sem, ml, mc)
    lab = read_labels_npz(tmp_path / "a" / "labels.npz")
    np.testing.assert_array_equal(lab.semantics, sem)
    np.testing.assert_array_equal(lab.mask_lidar, ml)
    np.testing.assert_array_equal(lab.mask_camera, mc)
    digest = [hashlib.sha256((tmp_path / d / "labels.npz").read_bytes()).hexdigest() for d in "ab"]
    assert digest[0] == digest[1]
    # readable by plain numpy, with exactly the Occ3D keys
    with np.load(tmp_path / "a" / "labels.npz") as z:
        assert sorted(z.files) == ["mask_camera", "mask_lidar", "semantics"]


def test_bool_masks_accepted(tmp_path, rng):
    sem, ml, mc = _labels(rng)
    np.savez(tmp_path / "l.npz", semantics=sem, mask_lidar=ml.astype(bool), mask_camera=mc.astype(bool))
    lab = read_labels_npz(tmp_path / "l.npz")
    assert lab.mask_lidar.dtype == np.uint8
    np.testing.assert_array_equal(lab.mask_camera, mc)


@pytest.mark.parametrize("case, match", [
    ("missing_key", r"missing array\(s\) \['mask_camera'\]"),
    ("shape", r"'semantics' has shape \(200, 200, 15\)"),
    ("dtype", r"'mask_lidar' has dtype int64"),
    ("value", r"'semantics' has value 18"),
    ("mask_value", r"'mask_camera' has value 2"),
])
def test_bad_labels_name_file_and_array(tmp_path, rng, case, match):
    sem, ml, mc = _labels(rng)
    arrays = dict(semantics=sem, mask_lidar=ml, mask_camera=mc)
    if case == "missing_key":
        del arrays["mask_camera"]
    elif case == "shape":
        arrays["semantics"] = sem[:, :, :15]
    elif case == "dtype":
        arrays["mask_lidar"] = ml.astype(np.int64)
    elif case == "value":
        arrays["semantics"] = sem.copy()
        arrays["semantics"][3, 4, 5] = 18
    elif case == "mask_value":
        arrays["mask_camera"] = mc.copy()
        arrays["mask_camera"][0, 0, 0] = 2
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match="bad.npz: (array )?" + match):
        read_labels_npz(tmp_path / "bad.npz")


def test_broken_or_missing_npz(tmp_path):
    (tmp_path / "broken.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="broken.npz: not a readable npz"):
        read_labels_npz(tmp_path / "broken.npz")
    with pytest.raises(FileNotFoundError, match="gone.npz"):
        read_labels_npz(tmp_path / "gone.npz")


def test_write_refuses_bad_arrays(tmp_path, rng):
    sem, ml, mc = _labels(rng)
    with pytest.raises(ValueError, match="semantics"):
        write_labels_npz(tmp_path / "x.npz", sem.astype(np.int32), ml, mc)
    assert not (tmp_path / "x.npz").exists()


# ---------------------------------------------------------------- annotations.json

def _ann():
    pose = {"translation": [1.0, 2.0, 0.0], "rotation": [1.0, 0, 0, 0]}
    cam = {"img_path": "CAM_FRONT/x.jpg", "intrinsics": np.eye(3).tolist(),
           "extrinsic": pose, "ego_pose": pose}
    info = {"timestamp": "1", "camera_sensor": {"CAM_FRONT": cam}, "ego_pose": pose,
            "gt_path": "gts/scene-0001/tok/labels.npz", "prev": "", "next": ""}
    return {"train_split": ["scene-0001"], "val_split": [],
            "scene_infos": {"scene-0001": {"tok": info}}}


def test_annotations_valid_and_file_roundtrip(tmp_path):
    (tmp_path / "annotations.json").write_text(json.dumps(_ann()))
    assert read_annotations(tmp_path / "annotations.json")["train_split"] == ["scene-0001"]
    legacy = _ann()  # the README's spelling "intrinsic" is accepted too
    cam = legacy["scene_infos"]["scene-0001"]["tok"]["camera_sensor"]["CAM_FRONT"]
    cam["intrinsic"] = cam.pop("intrinsics")
    validate_annotations(legacy)


@pytest.mark.parametrize("edit, match", [
    (lambda a: a.pop("val_split"), "missing top-level key 'val_split'"),
    (lambda a: a["train_split"].append("scene-0009"), "scene 'scene-0009'"),
    (lambda a: a["scene_infos"]["scene-0001"]["tok"].pop("gt_path"),
     r"\['scene-0001'\]\['tok'\]: missing field 'gt_path'"),
    (lambda a: a["scene_infos"]["scene-0001"]["tok"]["camera_sensor"]["CAM_FRONT"].pop("intrinsics"),
     r"\['CAM_FRONT'\]: missing field 'intrinsics'"),
    (lambda a: a["scene_infos"]["scene-0001"]["tok"]["ego_pose"].update(rotation=[1, 0, 0]),
     r"\['ego_pose'\]: translation must have 3"),
])
def test_bad_annotations(edit, match):
    a = copy.deepcopy(_ann())
    edit(a)
    with pytest.raises(ValueError, match=match):
        validate_annotations(a, "annotations.json")


def test_broken_annotations_json(tmp_path):
    (tmp_path / "annotations.json").write_text("{broken")
    with pytest.raises(ValueError, match="annotations.json: broken JSON"):
        read_annotations(tmp_path / "annotations.json")


# ---------------------------------------------------------------- down-sampling

def _brute_force(sem, f, thr):
    X, Y, Z = (s // f for s in sem.shape)
    out = np.empty((X, Y, Z), np.uint8)
    for i in range(X):
        for j in range(Y):
            for k in range(Z):
                block = sem[i * f:(i + 1) * f, j * f:(j + 1) * f, k * f:(k + 1) * f].ravel()
                counts = np.bincount(block, minlength=18)[:17]
                out[i, j, k] = int(np.argmax(counts)) if counts.sum() >= thr else FREE
    return out


def test_flat_road_survives_factor_4():
    # a one-voxel road layer: 16 road + 48 free per block; a plain majority would erase it
    sem = np.full((8, 8, 8), FREE, np.uint8)
    sem[:, :, 0] = 11
    out = downsample_majority(sem, 4)
    np.testing.assert_array_equal(out[:, :, 0], 11)
    np.testing.assert_array_equal(out[:, :, 1], FREE)
    plain_majority = np.full_like(out, FREE)  # what a naive vote gives
    assert not np.array_equal(out, plain_majority)


def test_threshold_and_ties_by_hand():
    assert [default_min_occupied(f) for f in (1, 2, 4, 8)] == [1, 1, 4, 16]
    sem = np.full((4, 4, 4), FREE, np.uint8)
    sem[0, 0, 0] = 4                         # a single car voxel in the block
    assert downsample_majority(sem, 4)[0, 0, 0] == FREE      # 1 < 4: dropped at f = 4
    assert downsample_majority(sem[:2, :2, :2], 2)[0, 0, 0] == 4   # kept at f = 2
    sem[0, 0, 1:4] = 4                       # a 4-voxel pole: kept
    assert downsample_majority(sem, 4)[0, 0, 0] == 4
    tie = np.full((2, 2, 2), FREE, np.uint8)
    tie[0, :, :] = 11                        # 4 road
    tie[1, :, :] = 4                         # 4 car: tie -> smaller index (car)
    assert downsample_majority(tie, 2)[0, 0, 0] == 4
    tie[1, 0, 0] = FREE                      # 4 road vs 3 car -> road
    assert downsample_majority(tie, 2)[0, 0, 0] == 11
    assert downsample_majority(tie, 2, min_occupied=8)[0, 0, 0] == FREE


def test_matches_brute_force(rng):
    sem = np.where(rng.random((8, 8, 8)) < 0.8, FREE, rng.integers(0, 17, (8, 8, 8))).astype(np.uint8)
    for f in (2, 4):
        np.testing.assert_array_equal(downsample_majority(sem, f),
                                      _brute_force(sem, f, default_min_occupied(f)))
    np.testing.assert_array_equal(downsample_majority(sem, 1), sem)


def test_masks_any_all():
    m = np.zeros((4, 4, 2), np.uint8)
    m[0, 0, 0] = 1
    m[2:4, 2:4, 0:2] = 1
    np.testing.assert_array_equal(downsample_mask(m, 2, "any")[:, :, 0], [[1, 0], [0, 1]])
    np.testing.assert_array_equal(downsample_mask(m, 2, "all")[:, :, 0], [[0, 0], [0, 1]])
    with pytest.raises(ValueError, match="mode"):
        downsample_mask(m, 2, "majority")


def test_downsample_errors():
    with pytest.raises(ValueError, match="not divisible by factor 3"):
        downsample_majority(np.zeros((4, 4, 4), np.uint8), 3)
    with pytest.raises(TypeError, match="uint8"):
        downsample_majority(np.zeros((4, 4, 4), np.int64), 2)
    with pytest.raises(ValueError, match="0..17"):
        downsample_majority(np.full((4, 4, 4), 20, np.uint8), 2)


def test_labels_at_preset_shapes(rng):
    lab = Occ3DLabels(*_labels(rng))
    assert labels_at_preset(lab, get_preset("tiny")).semantics.shape == (100, 100, 8)
    small = labels_at_preset(lab, get_preset("smoke"))
    assert small.semantics.shape == small.mask_camera.shape == (50, 50, 4)
    np.testing.assert_array_equal(labels_at_preset(lab, get_preset("paper")).semantics, lab.semantics)
