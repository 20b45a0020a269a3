"""The learning curve (``rwref.img2occ.studies.learning_curve``): its points are the run an
uninterrupted training would give, it resumes without training again, it refuses what it
cannot rebuild, and the CLI."""

import json
import os

import numpy as np
import pytest

from rwref.cli import main
from rwref.core.checkpoint import load_checkpoint
from rwref.img2occ import train as train_module
from rwref.img2occ.evaluate import evaluate_occ
from rwref.img2occ.labels import generate_labels
from rwref.img2occ.studies.learning_curve import CURVE_NAME, learning_curve, parse_points
from rwref.img2occ.train import TrainOptions, train_img2occ

OPTIONS = TrainOptions(val_every=50, val_samples=0, lr=5e-3, warmup=1, encoder_steps=2)


def test_parse_points_by_hand():
    assert parse_points("300,1000,3000") == [300, 1000, 3000]
    assert parse_points(" 5 , 7") == [5, 7]
    for bad in ("", "3,3", "5,2", "0,4", "a,4"):
        with pytest.raises(ValueError, match="--points"):
            parse_points(bad)


@pytest.fixture(scope="module")
def curve_run(smoke_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("curve") / "study"
    curve = learning_curve(smoke_data, "smoke", out, [2, 4], OPTIONS, "val", progress=False)
    return str(out), curve


def test_last_point_is_the_uninterrupted_run(curve_run, smoke_data, tmp_path):
    out, curve = curve_run
    # A 4-step run straight through, its labels written and scored the same way.
    run = tmp_path / "straight"
    train_img2occ(smoke_data, "smoke", run, TrainOptions(**{**OPTIONS.__dict__, "steps": 4}),
                  progress=False)
    generate_labels(run / "checkpoint.npz", smoke_data, tmp_path / "labels", "val",
                    progress=False)
    want = evaluate_occ(tmp_path / "labels", smoke_data, "val")
    assert curve["points"]["4"]["miou"] == float(want["miou"])
    with open(run / "calibration.json") as f:
        assert curve["points"]["4"]["threshold"] == json.load(f)["threshold"]
    # The snapshots hold steps 2 and 4 of that run: 4 bitwise equal, 2 different.
    straight, _, _ = load_checkpoint(run / "checkpoint.npz")
    for n, same in ((2, False), (4, True)):
        params, _, meta = load_checkpoint(os.path.join(out, f"step_{n:05d}", "checkpoint.npz"))
        assert meta["step"] == n and meta["total_steps"] == 4
        equal = all(np.array_equal(params[k], straight[k]) for k in straight)
        assert equal == same


def test_points_are_scored_label_rule_values(curve_run):
    _, curve = curve_run
    assert sorted(curve["points"], key=int) == ["2", "4"]
    # OPTIONS leaves multi_frame to the preset: the curve records the K it trained with
    assert OPTIONS.multi_frame is None and curve["options"]["multi_frame"] == 0
    for p in curve["points"].values():
        assert 0.0 <= p["miou"] <= 1.0 and 0.0 <= p["iou_geometry"] <= 1.0
        assert len(p["iou_per_class"]) == 18 and p["samples"] == 3
        assert 0.0 < p["threshold"] < 1.0


def test_resume_keeps_finished_points_without_training(curve_run, smoke_data, monkeypatch):
    out, curve = curve_run

    def no_training(*args, **kwargs):
        raise AssertionError("a finished curve trained again")
    monkeypatch.setattr(train_module, "train_img2occ", no_training)
    again = learning_curve(smoke_data, "smoke", out, [2, 4], OPTIONS, "val", progress=False)
    assert again == curve
    with open(os.path.join(out, CURVE_NAME)) as f:
        assert json.load(f) == curve


def test_a_curve_begun_before_an_option_existed_resumes(curve_run, smoke_data, tmp_path,
                                                         monkeypatch):
    # curve.json of an older version lacks the newer options (here --stereo): they count
    # with the value they default to, which is what that curve trained with; and an older
    # version recorded multi_frame None (the preset's K) where this one records the K
    import shutil
    out, curve = curve_run
    copy = tmp_path / "older"
    shutil.copytree(out, copy)
    with open(copy / CURVE_NAME) as f:
        c = json.load(f)
    del c["options"]["stereo"]
    c["options"]["multi_frame"] = None
    with open(copy / CURVE_NAME, "w") as f:
        json.dump(c, f)

    def no_training(*args, **kwargs):
        raise AssertionError("a finished curve trained again")
    monkeypatch.setattr(train_module, "train_img2occ", no_training)
    again = learning_curve(smoke_data, "smoke", copy, [2, 4], OPTIONS, "val", progress=False)
    assert again["points"] == curve["points"]


def test_refuses_other_options_and_a_lost_snapshot(curve_run, smoke_data, tmp_path):
    out, _ = curve_run
    other = TrainOptions(**{**OPTIONS.__dict__, "seed": 1})
    with pytest.raises(ValueError, match="other options or split"):
        learning_curve(smoke_data, "smoke", out, [2, 4], other, "val", progress=False)
    # A copy of the study without point 2: the run is already past it.
    import shutil
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    shutil.rmtree(copy / "step_00002")
    with open(copy / CURVE_NAME) as f:
        c = json.load(f)
    del c["points"]["2"]
    with open(copy / CURVE_NAME, "w") as f:
        json.dump(c, f)
    with pytest.raises(ValueError, match="past the point 2"):
        learning_curve(smoke_data, "smoke", copy, [2, 4], OPTIONS, "val", progress=False)


def test_cli(smoke_data, tmp_path, capsys):
    out = tmp_path / "cli"
    args = ["eval", "learning-curve", "--data", smoke_data, "--preset", "smoke", "--out",
            str(out), "--points", "1,2", "--val-samples", "0", "--encoder-steps", "0",
            "--no-progress"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    with open(out / CURVE_NAME) as f:
        curve = json.load(f)
    assert sorted(curve["points"], key=int) == ["1", "2"]
    assert f"{100 * curve['points']['2']['miou']:6.2f}" in printed
    assert curve["options"]["steps"] == 2 and curve["options"]["class_weights"] == "inv_sqrt"
    assert main([a if a != "1,2" else "2,1" for a in args]) == 2
    assert "--points" in capsys.readouterr().err
    assert main(args + ["--steps", "1"]) == 2
    assert "lies before the last of --points" in capsys.readouterr().err


def test_a_curve_over_the_start_of_a_longer_schedule(smoke_data, tmp_path, curve_run):
    """--steps beyond the last point: the run stops there, on the longer run's schedule, so
    its point 2 is the 4-step curve's point 2 bit for bit."""
    out, curve = curve_run
    part = learning_curve(smoke_data, "smoke", tmp_path / "part", [2], OPTIONS, "val",
                          progress=False, steps=4)
    assert part["points"]["2"] == curve["points"]["2"]
    params, _, meta = load_checkpoint(tmp_path / "part" / "step_00002" / "checkpoint.npz")
    assert meta["step"] == 2 and meta["total_steps"] == 4
    want, _, _ = load_checkpoint(os.path.join(out, "step_00002", "checkpoint.npz"))
    assert all(np.array_equal(params[k], want[k]) for k in want)


def test_a_snapshot_cut_before_its_label_rule_is_taken_again(curve_run, smoke_data, tmp_path):
    """Stopped between copying the checkpoint and writing its calibration.json: the next call
    takes the snapshot again from the run (still at that step) and scores the same point."""
    import shutil
    out, curve = curve_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    os.remove(copy / "step_00004" / "calibration.json")
    with open(copy / CURVE_NAME) as f:
        c = json.load(f)
    del c["points"]["4"]
    with open(copy / CURVE_NAME, "w") as f:
        json.dump(c, f)
    again = learning_curve(smoke_data, "smoke", copy, [2, 4], OPTIONS, "val", progress=False)
    assert again["points"] == curve["points"]
    assert os.path.isfile(copy / "step_00004" / "calibration.json")
