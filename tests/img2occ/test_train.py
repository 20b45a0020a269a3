"""Training on the smoke preset: the loss goes down, resume is exact, bad input fails clearly."""

import json
import os

import numpy as np
import pytest

from rwref.cli import main

# Every test here trains on the smoke preset: far too slow without the JIT.
pytestmark = pytest.mark.slow
from rwref.img2occ.run_files import CHECKPOINT_NAME, VAL_NAME
from rwref.img2occ.train import TrainOptions, train_img2occ
from rwref.core.checkpoint import load_checkpoint


def test_short_training_run_lowers_the_loss(smoke_run):
    out, m = smoke_run
    h = np.array(m["loss_history"])
    assert len(h) == 12 and np.isfinite(h).all()
    assert h[-4:].mean() < h[:4].mean() - 0.1, h
    assert os.path.isfile(os.path.join(out, CHECKPOINT_NAME))
    with open(os.path.join(out, VAL_NAME)) as f:
        val = json.load(f)
    assert list(val) == ["12"] and 0 <= val["12"]["miou"] <= 1


def test_resume_continues_exactly(smoke_data, tmp_path):
    opts = TrainOptions(steps=3, val_every=2, val_samples=1, checkpoint_every=1, warmup=1)
    full = train_img2occ(smoke_data, "smoke", tmp_path / "a", opts, progress=False)
    part = train_img2occ(smoke_data, "smoke", tmp_path / "b", opts, progress=False, stop_after=2)
    assert part["steps"] == 2
    rest = train_img2occ(smoke_data, "smoke", tmp_path / "b", opts, progress=False)
    assert rest["steps"] == 3
    assert rest["loss_history"] == full["loss_history"]
    pa, _, ma = load_checkpoint(tmp_path / "a" / CHECKPOINT_NAME)
    pb, _, mb = load_checkpoint(tmp_path / "b" / CHECKPOINT_NAME)
    for k in pa:
        np.testing.assert_array_equal(pa[k], pb[k], err_msg=k)
    assert ma["rng"] == mb["rng"]
    # K = None in the options is the preset's K, and the meta records the K trained with
    assert ma["options"]["multi_frame"] == mb["options"]["multi_frame"] == 0


def test_train_cli_and_bad_input(smoke_data, tmp_path, capsys):
    assert main(["train", "img2occ", "--data", str(tmp_path / "nowhere"), "--preset", "smoke",
                 "--out", str(tmp_path / "r"), "--steps", "1", "--no-progress"]) == 2
    assert "nowhere" in capsys.readouterr().err
    # a run folder holding a checkpoint of another preset is refused, not overwritten
    run = tmp_path / "r2"
    assert main(["train", "img2occ", "--data", smoke_data, "--preset", "smoke", "--out", str(run),
                 "--steps", "1", "--val-every", "1", "--val-samples", "1", "--no-progress"]) == 0
    assert main(["train", "img2occ", "--data", smoke_data, "--preset", "tiny", "--out", str(run),
                 "--steps", "2", "--no-progress"]) == 2
    assert "preset='smoke'" in capsys.readouterr().err
    # the encoder's 2D warm-up: the preset's 10 smoke steps ran above; 0 skips it, < 0 fails
    from rwref.img2occ.pretrain import ENCODER_CHECKPOINT
    assert (run / ENCODER_CHECKPOINT).is_file()
    assert load_checkpoint(run / ENCODER_CHECKPOINT)[2]["step"] == 10
    run0 = tmp_path / "r3"
    assert main(["train", "img2occ", "--data", smoke_data, "--preset", "smoke", "--out", str(run0),
                 "--steps", "1", "--val-samples", "0", "--encoder-steps", "0",
                 "--no-progress"]) == 0
    assert not (run0 / ENCODER_CHECKPOINT).exists()
    assert main(["train", "img2occ", "--data", smoke_data, "--preset", "smoke", "--out",
                 str(tmp_path / "r4"), "--steps", "1", "--encoder-steps", "-1",
                 "--no-progress"]) == 2
    assert "argument --encoder-steps: must be an integer >= 0" in capsys.readouterr().err


def test_sigint_resume_is_bitwise_exact(smoke_data, tmp_path):
    """Real SIGINTs into `rwref train img2occ` (the encoder warm-up, the chunked training
    with validation between chunks), then the same command again: every checkpoint of the
    run folder equals an uninterrupted run's bit for bit (same machine)."""
    import sys
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir))
    from _sigint import assert_same_checkpoint, sigint_resume_run, uninterrupted_run

    def command(out):
        return [sys.executable, "-m", "rwref.cli", "train", "img2occ", "--data", smoke_data,
                "--preset", "smoke", "--out", str(out), "--steps", "60", "--val-every", "20",
                "--val-samples", "1", "--checkpoint-every", "7", "--no-progress"]

    uninterrupted_run(command, tmp_path)
    assert sigint_resume_run(command(tmp_path / "cut"), tmp_path / "cut",
                             delays=(0.5, 1.5, 2.5, 1.0)) >= 1
    names = sorted(n for n in os.listdir(tmp_path / "full") if n.endswith(".npz"))
    assert CHECKPOINT_NAME in names
    for name in names:
        assert_same_checkpoint(tmp_path / "cut" / name, tmp_path / "full" / name)
    with open(tmp_path / "full" / VAL_NAME) as f, open(tmp_path / "cut" / VAL_NAME) as g:
        assert json.load(f) == json.load(g)            # the validation history too


def test_paper_loss_is_eq7_alone_and_an_explicit_option_adds_one_extra_back():
    # --paper-loss: no class weights, no auxiliary term, no 2D warm-up (Eq. 7 exactly);
    # the ablation of docs/results.md ("Table 1, one extra at a time") adds one back.
    from rwref.cli import build_parser
    from rwref.img2occ.cli import train_options
    from rwref.img2occ.train import TrainOptions

    def opts(*extra):
        return train_options(build_parser().parse_args(
            ["train", "img2occ", "--data", "d", "--out", "o", *extra]))

    paper = opts("--paper-loss")
    assert paper.class_weights == "none" and paper.encoder_steps == 0
    assert (paper.depth_net_weight, paper.metric_depth_weight, paper.termination_weight,
            paper.sem2d_weight, paper.free_space_weight) == (0.0,) * 5
    assert paper.depth_weight == 1.0          # L_dep is Eq. 7's own term
    default = opts()
    assert default == TrainOptions()          # no option: the library's defaults
    assert default.class_weights == "inv_sqrt" and default.encoder_steps is None
    assert opts("--paper-loss", "--class-weights", "inv_sqrt").class_weights == "inv_sqrt"
    assert opts("--paper-loss", "--encoder-steps", "1200").encoder_steps == 1200
    one = opts("--paper-loss", "--termination-weight", "3")
    assert one.termination_weight == 3.0 and one.depth_net_weight == 0.0
    assert one.class_weights == "none" and one.encoder_steps == 0
    assert opts("--class-weights", "none").class_weights == "none"
