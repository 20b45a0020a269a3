"""``rwref train vae`` / ``rwref eval vae`` / ``rwref tokens export`` on a hand-made data set
(two 3-keyframe scenes with random occupancy, smoke preset: 50 x 50 x 4 -> 25 x 25 latents)."""

import json
import os
import shutil
import sys

import numpy as np
import pytest

from rwref.amvae.tokens import load_tokens
from rwref.amvae.train import train_tokenizer
from rwref.cli import main

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "data"))
from _handmade import make_recordings  # noqa: E402

from rwref.data.writers import write_dataset  # noqa: E402


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    recs = make_recordings(seed=0, n_scenes=2, n_keyframes=3)
    root = tmp_path_factory.mktemp("amvae") / "ds"
    write_dataset(recs, root, split={"train": [recs[0].name], "val": [recs[1].name]},
                  labels2d_hw=[], source={"kind": "handmade"})
    return str(root)


@pytest.fixture(scope="module")
def runs(data_root, tmp_path_factory):
    """Two 2-step runs (vqvae, amvae) trained through the CLI."""
    out = tmp_path_factory.mktemp("runs")
    for v in ("vqvae", "amvae"):
        rc = main(["train", "vae", "--data", data_root, "--preset", "smoke", "--variant", v,
                   "--out", str(out / v), "--steps", "2", "--seed", "1", "--no-progress"])
        assert rc == 0
    return out


def test_train_writes_checkpoint_and_metrics(runs):
    m = json.loads((runs / "amvae" / "metrics.json").read_text())
    assert (runs / "amvae" / "checkpoint.npz").is_file()
    assert m["variant"] == "amvae" and m["steps"] == 2 and len(m["loss_history"]) == 2
    assert set(m["codebook_usage_train"]) == {"codebook_air", "codebook_nair"}
    assert all(np.isfinite(m["loss_history"]))
    assert m["tokenizer"]["nair_target"] == "non_air"        # DESIGN.md §5's default


def test_resume_is_exact(data_root, tmp_path):
    a = train_tokenizer(data_root, "smoke", "vqvae", tmp_path / "a", steps=4, seed=3, progress=False)
    train_tokenizer(data_root, "smoke", "vqvae", tmp_path / "b", steps=4, seed=3, progress=False,
                    stop_after=2)
    b = train_tokenizer(data_root, "smoke", "vqvae", tmp_path / "b", steps=4, seed=3, progress=False)
    assert b["loss_history"] == a["loss_history"]


def test_resume_with_another_variant_is_refused(runs, data_root, capsys):
    rc = main(["train", "vae", "--data", data_root, "--preset", "smoke", "--variant", "separate_only",
               "--out", str(runs / "amvae"), "--steps", "3", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "variant" in err


def test_eval_two_checkpoints_prints_table6(runs, data_root, tmp_path, capsys):
    out = tmp_path / "eval.json"
    rc = main(["eval", "vae", "--checkpoint", str(runs / "vqvae" / "checkpoint.npz"),
               str(runs / "amvae" / "checkpoint.npz"), "--data", data_root, "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0 and "Air-Mask" in text and "| yes | yes |" in text
    res = json.loads(out.read_text())
    assert [r["variant"] for r in res] == ["vqvae", "amvae"]
    for r in res:
        assert 0 <= r["miou_occ3d"] <= 1 and 0 <= r["iou_occworld"] <= 1
        assert len(r["iou_per_class"]) == 18 and r["setting"] == "(25^2, 16, 32)"
        assert r["seed"] == 1          # the runs fixture trains with --seed 1


def test_eval_variant_mismatch(runs, data_root, capsys):
    rc = main(["eval", "vae", "--checkpoint", str(runs / "vqvae" / "checkpoint.npz"),
               "--data", data_root, "--variant", "amvae"])
    assert rc == 2 and "trained as variant 'vqvae'" in capsys.readouterr().err


def test_tokens_export(runs, data_root, tmp_path, capsys):
    out = tmp_path / "tok"
    ckpt = str(runs / "amvae" / "checkpoint.npz")
    assert main(["tokens", "export", "--checkpoint", ckpt, "--data", data_root, "--out", str(out)]) == 0
    index = json.loads((out / "index.json").read_text())
    assert index["variant"] == "amvae" and index["groups"] == 2 and len(index["scenes"]) == 2
    for scene, info in index["scenes"].items():
        t = load_tokens(out / info["file"])
        assert t["indices"].shape == (3, 2, 25, 25) and t["indices"].dtype == np.int16
        assert t["codebooks"].shape == (2, 32, 8) and t["variant"] == "amvae" and t["scene"] == scene
        assert t["sample_tokens"].dtype.kind == "U" and len(set(t["sample_tokens"])) == 3
        assert t["indices"].min() >= 0 and t["indices"].max() < 32
    assert not [f for f in os.listdir(out) if f.endswith(".tmp")]
    # Another checkpoint into the same folder: refused unless --overwrite.
    other = str(runs / "vqvae" / "checkpoint.npz")
    assert main(["tokens", "export", "--checkpoint", other, "--data", data_root, "--out", str(out)]) == 2
    assert "already holds tokens" in capsys.readouterr().err
    assert main(["tokens", "export", "--checkpoint", other, "--data", data_root, "--out", str(out),
                 "--overwrite"]) == 0


def test_tokens_decode_back_to_the_reconstruction(runs, data_root, tmp_path):
    from rwref.amvae.data import load_occupancy
    from rwref.amvae.run_files import load_tokenizer
    from rwref.config import get_preset
    model, meta = load_tokenizer(runs / "amvae" / "checkpoint.npz")
    data = load_occupancy(data_root, get_preset("smoke"), "val")
    assert main(["tokens", "export", "--checkpoint", str(runs / "amvae" / "checkpoint.npz"),
                 "--data", data_root, "--out", str(tmp_path), "--split", "val"]) == 0
    t = load_tokens(tmp_path / f"{data.scenes[0]}.npz")
    pred, _ = model.reconstruct(data.occ[:1])
    assert np.array_equal(model.decode_indices(t["indices"][:1].astype(np.int64)), pred)


def test_bad_inputs_are_named(runs, data_root, tmp_path, capsys):
    # a checkpoint that is not a tokenizer
    from rwref.core.checkpoint import save_checkpoint
    save_checkpoint(tmp_path / "other.npz", {"w": np.zeros(2)}, meta={"model": "world"})
    assert main(["eval", "vae", "--checkpoint", str(tmp_path / "other.npz"), "--data", data_root]) == 2
    assert "not a tokenizer checkpoint" in capsys.readouterr().err
    # a missing data folder
    assert main(["train", "vae", "--data", str(tmp_path / "nope"), "--preset", "smoke",
                 "--out", str(tmp_path / "r"), "--no-progress"]) == 2
    assert "no such folder" in capsys.readouterr().err
    # a label outside 0..17 in one Occ3D file
    bad = tmp_path / "bad"
    shutil.copytree(data_root, bad)
    gts = [os.path.join(d, f) for d, _, fs in os.walk(bad / "gts") for f in fs if f == "labels.npz"]
    for path in gts:                                     # every file: train and val alike
        with np.load(path) as f:
            arrays = dict(f)
        arrays["semantics"][3, 4, 5] = 18
        np.savez(path, **arrays)
    assert main(["train", "vae", "--data", str(bad), "--preset", "smoke", "--out", str(tmp_path / "r2"),
                 "--steps", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "18" in err and "labels.npz" in err


def test_dead_code_restart_is_optional(data_root, tmp_path):
    from rwref.amvae.run_files import load_tokenizer
    kw = dict(steps=3, seed=5, progress=False)
    train_tokenizer(data_root, "smoke", "vqvae", tmp_path / "plain", **kw)
    m = train_tokenizer(data_root, "smoke", "vqvae", tmp_path / "restart", restart_dead=1, **kw)
    plain, _ = load_tokenizer(tmp_path / "plain" / "checkpoint.npz")
    restarted, _ = load_tokenizer(tmp_path / "restart" / "checkpoint.npz")
    # same seed, same batches: only the restarted codes differ, the trunk moved the same way
    # until the first restart changed the quantised latents
    moved = np.abs(plain.params["codebook"] - restarted.params["codebook"]).max(axis=1) > 1e-3
    assert moved.any() and not moved.all()
    assert any(log["codebook.dead"] >= 1 for log in m["usage_log_this_run"][1:])


def test_groups_flag_gives_each_pass_more_codes(data_root, tmp_path):
    """--groups 4 on the AM-VAE: two code indices per pass and cell (four in all),
    each of the preset's D channels, and tokens with G = 4 columns."""
    rc = main(["train", "vae", "--data", data_root, "--preset", "smoke", "--variant", "amvae",
               "--groups", "4", "--out", str(tmp_path / "g4"), "--steps", "1", "--no-progress"])
    assert rc == 0
    m = json.loads((tmp_path / "g4" / "metrics.json").read_text())
    assert m["tokenizer"]["groups"] == 4 and m["tokenizer"]["code_dim"] == 8   # smoke D = 8
    rc = main(["tokens", "export", "--checkpoint", str(tmp_path / "g4" / "checkpoint.npz"),
               "--data", data_root, "--out", str(tmp_path / "tok")])
    assert rc == 0
    t = load_tokens(tmp_path / "tok" / "scene-0001.npz")
    assert t["indices"].ndim == 4 and t["indices"].shape[1] == 4      # (frames, G, h, w)
    # an odd G cannot be split between the air and non-air passes
    rc = main(["train", "vae", "--data", data_root, "--preset", "smoke", "--variant", "amvae",
               "--groups", "3", "--out", str(tmp_path / "g3"), "--steps", "1", "--no-progress"])
    assert rc != 0
    assert not (tmp_path / "g3").exists()          # refused before anything was written


def test_nair_target_flag_reaches_the_checkpoint(data_root, tmp_path):
    """--nair-target all (the earlier reading, an ablation) is stored in the tokenizer
    config and comes back with the checkpoint; the default is DESIGN.md's non_air."""
    from rwref.amvae.run_files import load_tokenizer
    rc = main(["train", "vae", "--data", data_root, "--preset", "smoke", "--variant", "amvae",
               "--nair-target", "all", "--out", str(tmp_path / "all"), "--steps", "1",
               "--no-progress"])
    assert rc == 0
    model, _ = load_tokenizer(tmp_path / "all" / "checkpoint.npz")
    assert model.cfg.nair_target == "all"
    m = json.loads((tmp_path / "all" / "metrics.json").read_text())
    assert m["tokenizer"]["nair_target"] == "all"
    assert m["loss_history"][0] > 0


def test_resume_refuses_another_nair_target(runs, data_root, capsys):
    rc = main(["train", "vae", "--data", data_root, "--preset", "smoke", "--variant", "amvae",
               "--nair-target", "all", "--seed", "1", "--out", str(runs / "amvae"), "--steps", "3",
               "--no-progress"])
    assert rc == 2 and "nair_target=non_air (this run: all)" in capsys.readouterr().err


@pytest.mark.slow
def test_sigint_resume_is_bitwise_exact(data_root, tmp_path):
    """Real Ctrl-C (SIGINT) into `rwref train vae`, at a few moments, then the same command
    again: the final checkpoint equals an uninterrupted run's, array by array and bit by bit
    (same machine)."""
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
    from _sigint import assert_same_checkpoint, sigint_resume_run, uninterrupted_run

    def command(out):
        return [sys.executable, "-m", "rwref.cli", "train", "vae", "--data", data_root,
                "--preset", "smoke", "--variant", "amvae", "--out", str(out), "--steps", "60",
                "--seed", "5", "--checkpoint-every", "5", "--no-progress"]

    uninterrupted_run(command, tmp_path)
    assert sigint_resume_run(command(tmp_path / "cut"), tmp_path / "cut") >= 1
    assert_same_checkpoint(tmp_path / "cut" / "checkpoint.npz", tmp_path / "full" / "checkpoint.npz")


def test_token_export_is_atomic_and_refuses_foreign_folders(runs, data_root, tmp_path, capsys,
                                                            ctrl_c_on_call):
    from rwref.amvae import tokens as tokens_mod
    from rwref.data.checksums import dataset_checksums
    ckpt = str(runs / "amvae" / "checkpoint.npz")

    def export(out):
        return main(["tokens", "export", "--checkpoint", ckpt, "--data", data_root,
                     "--out", str(out)])

    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "keep.txt").write_text("mine")
    assert export(notes) == 2 and "holds no token set" in capsys.readouterr().err
    assert (notes / "keep.txt").read_text() == "mine"
    out = tmp_path / "tokens"
    assert export(out) == 0
    first = dataset_checksums(out)
    calls = ctrl_c_on_call(tokens_mod, "atomic_savez", 2)      # while writing the 2nd scene
    assert export(out) == 130 and calls["n"] == 2
    assert dataset_checksums(out) == first                  # the earlier set, untouched
    assert sorted(os.listdir(tmp_path)) == ["notes", "tokens"]   # no temporary folder left
