"""The carving study (``rwref.img2occ.studies.carve``): back-projection and votes by hand, bad
input, and the study's density row equal to ``rwref labels generate`` + ``rwref eval occ``."""

import json
import os

import numpy as np
import pytest

from rwref.cli import main
from rwref.config import GridConfig
from rwref.img2occ.studies.carve import (SOURCES, backproject, carve, source_study,
                                         vote_classes)

GRID = GridConfig(range_min=(0.0, 0.0, 0.0), range_max=(4.0, 4.0, 2.0), voxel_size=1.0)


def test_backproject_by_hand():
    K = np.array([[10.0, 0.0, 2.0], [0.0, 10.0, 1.5], [0.0, 0.0, 1.0]])
    c2e = np.eye(4)
    c2e[:3, 3] = [1.0, 2.0, 3.0]
    depth = np.zeros((3, 4))
    depth[0, 1] = 2.0                     # pixel u = 1, v = 0: centre (1.5, 0.5)
    p = backproject(depth, K, c2e)
    # camera (2 (1.5 - 2) / 10, 2 (0.5 - 1.5) / 10, 2) = (-0.1, -0.2, 2), then + (1, 2, 3)
    np.testing.assert_allclose(p[0, 1], [0.9, 1.8, 5.0], atol=1e-12)
    np.testing.assert_allclose(p[2, 3], [1.0, 2.0, 3.0])      # depth 0: the camera centre
    R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])   # OpenCV -> ego
    c2e[:3, :3] = R
    np.testing.assert_allclose(backproject(depth, K, c2e)[0, 1],
                               R @ [-0.1, -0.2, 2.0] + [1.0, 2.0, 3.0], atol=1e-12)


def test_votes_by_hand():
    pts = np.array([[0.5, 0.5, 0.5], [0.2, 0.9, 0.1], [0.7, 0.3, 0.6],    # voxel (0, 0, 0)
                    [2.5, 1.5, 1.5], [2.1, 1.9, 1.2],                      # voxel (2, 1, 1)
                    [9.0, 0.5, 0.5], [0.5, 0.5, -0.1]])                    # outside
    cls = np.array([4, 9, 4, 5, 2, 1, 1])
    g = vote_classes(pts, cls, GRID)
    assert g.shape == (4, 4, 2) and g.dtype == np.uint8
    assert g[0, 0, 0] == 4                # two votes for 4, one for 9
    assert g[2, 1, 1] == 2                # a tie (5 and 2): the lower class
    assert (g == 17).sum() == 4 * 4 * 2 - 2                     # nothing else, not the outside
    assert (vote_classes(np.zeros((0, 3)), np.zeros(0, np.int64), GRID) == 17).all()


def test_carve_uses_only_valid_pixels():
    K = np.array([[[1.0, 0, 0.5], [0, 1.0, 0.5], [0, 0, 1.0]]])
    c2e = np.eye(4)[None]                 # camera z along the ego z axis
    depths = np.array([[[1.5]]])          # one pixel at (0, 0, 1.5): voxel (0, 0, 1)
    g = carve(depths, np.array([[[7]]]), np.array([[[True]]]), K, c2e, GRID)
    assert g[0, 0, 1] == 7 and (g == 17).sum() == g.size - 1
    g = carve(depths, np.array([[[7]]]), np.array([[[False]]]), K, c2e, GRID)
    assert (g == 17).all()


def test_bad_input_is_named():
    K, c2e = np.eye(3), np.eye(4)
    with pytest.raises(ValueError, match="depth: non-finite"):
        backproject(np.full((2, 2), np.nan), K, c2e)
    with pytest.raises(ValueError, match="K"):
        backproject(np.ones((2, 2)), np.eye(4), c2e)
    with pytest.raises(ValueError, match=r"classes: values must lie in 0..16"):
        vote_classes(np.zeros((1, 3)), np.array([17]), GRID)
    with pytest.raises(ValueError, match="classes: expected"):
        vote_classes(np.zeros((2, 3)), np.array([1]), GRID)
    with pytest.raises(ValueError, match="must match depths"):
        carve(np.ones((1, 2, 2)), np.ones((1, 2, 3), np.int64), np.ones((1, 2, 2), bool),
              K[None], c2e[None], GRID)


def test_density_row_is_what_labels_generate_and_eval_occ_give(smoke_data, smoke_run,
                                                                tmp_path):
    ckpt = os.path.join(smoke_run[0], "checkpoint.npz")
    res = source_study(ckpt, smoke_data, "val", progress=False)
    assert res["samples"] >= 1
    assert set(res["rules"]) == set(SOURCES) | {"density rule (rwref labels generate)"}
    out = str(tmp_path / "labels")
    assert main(["labels", "generate", "--checkpoint", ckpt, "--data", smoke_data, "--out", out,
                 "--split", "val", "--no-progress"]) == 0
    md = str(tmp_path / "t1.md")
    assert main(["eval", "occ", "--pred", out, "--data", smoke_data, "--out-md", md]) == 0
    with open(md.replace(".md", ".json")) as f:
        want = json.load(f)
    got = res["rules"]["density rule (rwref labels generate)"]
    assert got["miou"] == pytest.approx(want["miou"], abs=1e-12)
    ious = [None if not np.isfinite(x) else float(x) for x in got["ious"]]
    assert ious == pytest.approx(want["iou_per_class"], abs=1e-12)
    for name in SOURCES:
        assert 0.0 <= res["rules"][name]["miou"] <= 1.0
    js = str(tmp_path / "sources.json")
    assert main(["eval", "occ-sources", "--checkpoint", ckpt, "--data", smoke_data, "--out", js,
                 "--no-progress"]) == 0
    with open(js) as f:
        saved = json.load(f)
    assert saved["rules"]["LiDAR depth + LiDAR classes"]["miou"] == pytest.approx(
        res["rules"]["LiDAR depth + LiDAR classes"]["miou"])
    assert main(["eval", "occ-sources", "--checkpoint", str(tmp_path / "nope.npz"),
                 "--data", smoke_data, "--no-progress"]) == 2
