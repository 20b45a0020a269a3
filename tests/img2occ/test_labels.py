"""Label generation (Occ3D labels.npz at 0.4 m) and the Occ3D-style evaluation."""

import json
import os
import shutil

import numpy as np
import pytest

from rwref.cli import main
from rwref.config import get_preset
from rwref.data.occ3d import (OCC3D_SHAPE, downsample_majority, gt_relpath, read_annotations,
                              read_labels_npz)
from rwref.img2occ.evaluate import evaluate_occ
from rwref.img2occ.labels import MANIFEST, upsample_to_occ3d
from rwref.img2occ.predict import predict_occupancy
from rwref.img2occ.run_files import load_img2occ
from rwref.img2occ.inputs import prepare_sample


def test_upsample_round_trip(rng):
    coarse = rng.integers(0, 18, (5, 4, 2)).astype(np.uint8)
    fine = upsample_to_occ3d(coarse, 4)
    assert fine.shape == (20, 16, 8)
    assert (fine[4:8, 0:4, 4:8] == coarse[1, 0, 1]).all()
    np.testing.assert_array_equal(downsample_majority(fine, 4, min_occupied=1), coarse)


@pytest.fixture(scope="module")
def labels_dir(smoke_run, smoke_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("img2occ_labels") / "labels"
    ckpt = os.path.join(smoke_run[0], "checkpoint.npz")
    assert main(["labels", "generate", "--checkpoint", ckpt, "--data", smoke_data, "--out",
                 str(out), "--no-progress"]) == 0
    return str(out)


@pytest.mark.slow
def test_generated_labels_are_valid_occ3d(labels_dir, smoke_data, smoke_run):
    ann = read_annotations(os.path.join(smoke_data, "annotations.json"))
    n = 0
    model, meta = load_img2occ(os.path.join(smoke_run[0], "checkpoint.npz"))
    from rwref.data.dataset import TinyDataset
    ds = TinyDataset(smoke_data, get_preset("smoke"), "all")
    for scene, samples in ann["scene_infos"].items():
        for token in samples:
            lab = read_labels_npz(os.path.join(labels_dir, gt_relpath(scene, token)))  # validates
            assert lab.semantics.shape == OCC3D_SHAPE
            np.testing.assert_array_equal(lab.mask_lidar, lab.mask_camera)
            assert 0 < lab.mask_camera.mean() < 1
            n += 1
    assert n == len(ds)
    with open(os.path.join(labels_dir, MANIFEST)) as f:
        man = json.load(f)
    # the run's calibrated threshold and surface layers are the defaults
    with open(os.path.join(smoke_run[0], "calibration.json")) as f:
        calib = json.load(f)
    assert man["threshold"] == calib["threshold"]
    layers = calib["surface_layers"]["layers"]
    assert man["surface_layers"] == layers
    # smoke: 1.6 m voxels from z = -1 m, the ground (z = 0) in fine layer 2 of 4
    assert layers[11] == 2
    sub = np.arange(OCC3D_SHAPE[2]) % 4
    surface_voxels = 0
    for scene, samples in ann["scene_infos"].items():
        for token in samples:
            sem = read_labels_npz(os.path.join(labels_dir, gt_relpath(scene, token))).semantics
            for c in np.flatnonzero(np.array(layers) >= 0):
                z_of_c = np.nonzero(sem == c)[2]
                assert (sub[z_of_c] == layers[c]).all()     # only in the class's layer
                surface_voxels += z_of_c.size
    assert surface_voxels > 0
    # the file at 0.4 m down-samples back to the model's own prediction at 1.6 m
    s = ds[0]
    inputs, _ = prepare_sample(s, model.spec)
    pred, _ = predict_occupancy(model, inputs, man["threshold"])
    name, _, rec = ds.index[0]
    lab = read_labels_npz(os.path.join(labels_dir, gt_relpath(name, rec.token)))
    np.testing.assert_array_equal(downsample_majority(lab.semantics, 4, min_occupied=1), pred)
    assert man["samples"] == n and man["preset"] == "smoke"
    assert read_annotations(os.path.join(labels_dir, "annotations.json"))["val_split"]


@pytest.mark.slow
def test_full_blocks_copy_every_layer(labels_dir, smoke_data, smoke_run, tmp_path):
    out = tmp_path / "full"
    ckpt = os.path.join(smoke_run[0], "checkpoint.npz")
    assert main(["labels", "generate", "--checkpoint", ckpt, "--data", smoke_data, "--out",
                 str(out), "--split", "val", "--full-blocks", "--no-progress"]) == 0
    with open(out / MANIFEST) as f:
        assert json.load(f)["surface_layers"] is None
    ann = read_annotations(os.path.join(smoke_data, "annotations.json"))
    flat = np.isin(np.arange(18), [11, 12, 13, 14])
    more = 0
    for scene in ann["val_split"]:
        for token in ann["scene_infos"][scene]:
            full = read_labels_npz(os.path.join(out, gt_relpath(scene, token))).semantics
            layered = read_labels_npz(os.path.join(labels_dir, gt_relpath(scene, token))).semantics
            # the same coarse prediction; only flat voxels outside their layer differ
            np.testing.assert_array_equal(downsample_majority(full, 4, min_occupied=1),
                                          downsample_majority(layered, 4, min_occupied=1))
            diff = full != layered
            assert flat[full[diff]].all() and (layered[diff] == 17).all()
            more += int(diff.sum())
    assert more > 0


@pytest.mark.slow
def test_eval_occ_table(labels_dir, smoke_data, tmp_path, capsys):
    md = tmp_path / "table.md"
    assert main(["eval", "occ", "--pred", labels_dir, "--data", smoke_data, "--out-md",
                 str(md)]) == 0
    out = capsys.readouterr().out
    assert "| Method | GT | mIoU | Others | barrier" in out and md.read_text().startswith("| Method")
    res = evaluate_occ(labels_dir, smoke_data, "val")
    assert 0 <= res["miou"] <= 1 and res["samples"] == 3
    # the JSON beside the table holds the same numbers, absent classes as null
    saved = json.loads((tmp_path / "table.json").read_text())
    assert saved["samples"] == 3 and saved["miou"] == pytest.approx(res["miou"], abs=1e-12)
    for ours, theirs in zip(saved["iou_per_class"], res["ious"]):
        assert (ours is None) == (not np.isfinite(theirs))
    assert np.array_equal(np.array(saved["confusion"]), res["conf"])
    # the ground truth against itself is perfect on the classes it has (a wrong mask or a
    # free class in the mean would break this)
    gt = evaluate_occ(smoke_data, smoke_data, "all")
    present = np.isfinite(gt["ious"][:17])
    assert gt["miou"] == 1.0 and present.any()
    coarse = evaluate_occ(labels_dir, smoke_data, "val", grid="preset", preset="smoke")
    assert 0 <= coarse["miou"] <= 1


@pytest.mark.slow
def test_eval_and_labels_bad_input(labels_dir, smoke_data, smoke_run, tmp_path, capsys):
    broken = tmp_path / "pred"
    shutil.copytree(labels_dir, broken)
    ann = read_annotations(os.path.join(smoke_data, "annotations.json"))
    scene = ann["val_split"][0]
    token = next(iter(ann["scene_infos"][scene]))
    os.remove(broken / gt_relpath(scene, token))
    # with its manifest, the set is refused as a whole (one file fewer than it counts) ...
    assert main(["eval", "occ", "--pred", str(broken), "--data", smoke_data]) == 2
    assert "counts 6 label files but the folder holds 5" in capsys.readouterr().err
    # ... and predictions from elsewhere (no manifest) name the sample that is missing
    os.remove(broken / "img2occ_labels.json")
    assert main(["eval", "occ", "--pred", str(broken), "--data", smoke_data]) == 2
    err = capsys.readouterr().err
    assert token in err and "missing" in err
    assert main(["eval", "occ", "--pred", labels_dir, "--data", smoke_data, "--grid",
                 "preset"]) == 2
    assert "--preset" in capsys.readouterr().err
    # a checkpoint of another model
    bogus = tmp_path / "bogus.npz"
    from rwref.core.checkpoint import save_checkpoint
    save_checkpoint(bogus, {"w": np.zeros(2)}, meta={"model": "vae"})
    assert main(["labels", "generate", "--checkpoint", str(bogus), "--data", smoke_data,
                 "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    assert "not an Img2Occ checkpoint" in capsys.readouterr().err


@pytest.mark.slow
def test_label_sets_never_overwrite_inputs_and_are_replaced_whole(smoke_data, smoke_run, tmp_path,
                                                                  capsys, monkeypatch,
                                                                  ctrl_c_on_call):
    from rwref.data.checksums import dataset_checksums
    ckpt = os.path.join(smoke_run[0], "checkpoint.npz")
    data_before = dataset_checksums(smoke_data)

    def generate(out):
        return main(["labels", "generate", "--checkpoint", ckpt, "--data", smoke_data,
                     "--out", str(out), "--no-progress"])

    # the data set itself, a folder inside it, a folder holding it, the run folder
    for out in (smoke_data, os.path.join(smoke_data, "gts"), os.path.dirname(smoke_data),
                smoke_run[0]):
        assert generate(out) == 2
        assert "labels would overwrite it" in capsys.readouterr().err
    # a non-empty folder that is no label set
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    assert generate(other) == 2 and "not a label set" in capsys.readouterr().err
    assert (other / "keep.txt").read_text() == "mine"
    assert dataset_checksums(smoke_data) == data_before
    # an interrupted run into an existing set leaves that set as it was, and nothing else
    out = tmp_path / "labels"
    assert generate(out) == 0
    first = dataset_checksums(out)
    from rwref.img2occ import labels as labels_mod
    calls = ctrl_c_on_call(labels_mod, "write_labels_npz", 3)  # while writing the 3rd file
    assert generate(out) == 130                                       # Ctrl-C's exit code
    assert calls["n"] == 3
    assert dataset_checksums(out) == first
    assert sorted(os.listdir(tmp_path)) == ["labels", "notes"]     # no temporary folder left
    # a set with a file more than its manifest counts is refused by the evaluation
    monkeypatch.undo()
    extra = out / "gts" / "scene-x" / "t" / "labels.npz"
    extra.parent.mkdir(parents=True)
    shutil.copyfile(next((out / "gts").rglob("labels.npz")), extra)
    assert main(["eval", "occ", "--pred", str(out), "--data", smoke_data]) == 2
    assert "a mixed or partial label set" in capsys.readouterr().err
