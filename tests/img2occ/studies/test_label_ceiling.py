"""The label ceiling (``rwref.img2occ.studies.label_ceiling``): neighbour frames and their poses by
hand, only static classes from the neighbours, its one-frame row equal to the carving
study's "LiDAR depth + LiDAR classes", and the CLI."""

import json
import os

import numpy as np
import pytest

from rwref.cli import main
from rwref.data.classes import OCC3D_CLASSES
from rwref.img2occ.studies.carve import source_study
from rwref.img2occ.studies.label_ceiling import (STATIC_CLASSES, _static_only,
                                                 frames_to_frame, label_ceiling,
                                                 neighbour_frames)


def test_neighbour_frames_by_hand():
    assert neighbour_frames(12, (10, 20), 0) == [12]
    assert neighbour_frames(12, (10, 20), 2) == [12, 10, 11, 13, 14]
    assert neighbour_frames(10, (10, 20), 2) == [10, 11, 12]          # clipped at the start
    assert neighbour_frames(19, (10, 20), 3) == [19, 16, 17, 18]      # and at the end
    with pytest.raises(ValueError, match="k >= 0"):
        neighbour_frames(12, (10, 20), -1)
    with pytest.raises(ValueError, match="not in its scene"):
        neighbour_frames(9, (10, 20), 1)


def test_frames_to_frame_by_hand():
    def pose(yaw, x, y):
        c, s = np.cos(yaw), np.sin(yaw)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:2, 3] = [x, y]
        return T
    c2e = np.eye(4)[None]
    # The same frame: the camera pose is unchanged.
    np.testing.assert_allclose(frames_to_frame(pose(0.3, 5, 1), pose(0.3, 5, 1), c2e), c2e,
                               atol=1e-12)
    # Frame s is 2 m ahead of t along t's x axis (yaw 90 degrees: global +y), and turned
    # 90 degrees left: s's origin is (2, 0) in t's frame and s's x axis is t's y axis.
    T = frames_to_frame(pose(np.pi / 2, 5, 1), pose(np.pi, 5, 3), c2e)[0]
    np.testing.assert_allclose(T @ [0, 0, 0, 1], [2, 0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(T @ [1, 0, 0, 1], [2, 1, 0, 1], atol=1e-12)


def test_static_classes_and_the_filter():
    names = {OCC3D_CLASSES[c] for c in STATIC_CLASSES}
    assert names == {"barrier", "traffic_cone", "driveable_surface", "other_flat", "sidewalk",
                     "terrain", "manmade", "vegetation"}
    labels = np.array([OCC3D_CLASSES.index("car"), OCC3D_CLASSES.index("terrain"),
                       OCC3D_CLASSES.index("pedestrian"), OCC3D_CLASSES.index("manmade")])
    np.testing.assert_array_equal(_static_only(labels, np.array([True, True, True, False])),
                                  [False, True, False, False])


def test_one_frame_row_is_the_carving_study_and_the_cli(smoke_data, smoke_run, tmp_path):
    ckpt = os.path.join(smoke_run[0], "checkpoint.npz")
    res = label_ceiling(ckpt, smoke_data, "val", frames=(1, 0), progress=False)
    assert res["samples"] >= 1
    one = res["rows"]["LiDAR depth + classes, frame t only, run grid"]
    study = source_study(ckpt, smoke_data, "val", progress=False)
    want = study["rules"]["LiDAR depth + LiDAR classes"]
    assert one["miou"] == pytest.approx(want["miou"], abs=1e-12)
    np.testing.assert_allclose(one["ious"], want["ious"], atol=1e-12)
    assert {r["k"] for r in res["rows"].values()} == {0, 1} and len(res["rows"]) == 4
    for r in res["rows"].values():
        assert 0.0 <= r["miou"] <= 1.0
    js = str(tmp_path / "ceiling.json")
    assert main(["eval", "label-ceiling", "--checkpoint", ckpt, "--data", smoke_data,
                 "--frames", "0,1", "--out", js, "--no-progress"]) == 0
    with open(js) as f:
        saved = json.load(f)
    assert saved["rows"]["LiDAR depth + classes, frame t only, run grid"]["miou"] == \
        pytest.approx(one["miou"])
    assert main(["eval", "label-ceiling", "--checkpoint", ckpt, "--data", smoke_data,
                 "--frames", "a,b", "--no-progress"]) == 2
    assert main(["eval", "label-ceiling", "--checkpoint", str(tmp_path / "nope.npz"),
                 "--data", smoke_data, "--no-progress"]) == 2
    with pytest.raises(ValueError, match="k >= 0"):
        label_ceiling(ckpt, smoke_data, "val", frames=(-1,), progress=False)
