"""`rwref train world` / `rwref eval world` end to end on a hand-made data set.

The data set: the data tests' hand-made recordings (tests/data/_handmade.py), two scenes
of 12 keyframes (one straight, one turning), 2 windows each. The tokenizer: the smoke
AM-VAE after one training step (its tokens are poor, but real: the pipeline is what is
tested here; learning is tested on the synthetic task in test_train.py).
"""

import json
import os
import sys

import numpy as np
import pytest

from rwref.cli import main

sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir, "data"))
from _handmade import make_recordings  # noqa: E402


def _dataset(root, n_keyframes):
    from rwref.data.writers import write_dataset
    recs = make_recordings(seed=0, n_scenes=2, n_keyframes=n_keyframes)
    write_dataset(recs, root, split={"train": [recs[0].name], "val": [recs[1].name]},
                  source={"kind": "handmade"})
    return str(root)


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    """(data dir, tokens dir) with a 1-step smoke tokenizer's tokens of every sample."""
    from rwref.amvae.data import load_occupancy
    from rwref.amvae.tokens import export_tokens
    from rwref.amvae.run_files import load_tokenizer
    from rwref.amvae.train import train_tokenizer
    from rwref.config import get_preset
    base = tmp_path_factory.mktemp("world_cli")
    data = _dataset(base / "data", 12)
    m = train_tokenizer(data, "smoke", "amvae", str(base / "vae"), steps=1, progress=False)
    vae, meta = load_tokenizer(m["checkpoint"])
    export_tokens(vae, meta, load_occupancy(data, get_preset("smoke"), "all"), str(base / "tokens"),
                  m["checkpoint"])
    return data, str(base / "tokens"), base


def _run(argv, capsys):
    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.mark.slow
def test_train_resume_and_eval(pipeline, tmp_path, capsys):
    data, tokens, _ = pipeline
    run = str(tmp_path / "run")
    rc, out, err = _run(["train", "world", "--tokens", tokens, "--data", data, "--preset", "smoke",
                         "--out", run, "--steps", "2", "--no-progress"], capsys)
    assert rc == 0, err
    assert json.loads(out)["steps"] == 2
    # resume: the same command with more steps continues from step 2
    rc, out, err = _run(["train", "world", "--tokens", tokens, "--data", data, "--preset", "smoke",
                         "--out", run, "--steps", "3", "--no-progress"], capsys)
    assert rc == 0, err
    from rwref.core.checkpoint import load_checkpoint
    _, _, meta = load_checkpoint(os.path.join(run, "checkpoint.npz"))
    assert meta["step"] == 3 and len(meta["history"]) == 3
    md = str(tmp_path / "results.md")
    rc, out, err = _run(["eval", "world", "--checkpoint", run, "--tokens", tokens,
                         "--tokens-camera", tokens, "--data", data, "--out-md", md,
                         "--no-progress"], capsys)
    assert rc == 0, err
    text = open(md).read()
    for row in ("| Copy&Paste | 3D-Occ |", "| rwref world model | 3D-Occ |",
                "| rwref world model | Camera |", "| Constant velocity | - |", "ST-P3",
                "Occ3D convention", "Copy&Paste in token space"):
        assert row in text, row
    res = json.load(open(str(tmp_path / "results.json")))
    assert res["windows"] == 2 and res["future"] == 6
    occ = res["forecast"]["3d-occ"]["occworld"]
    assert len(occ["miou"]) == 6 and all(0 <= v <= 1 for v in occ["miou"] + occ["iou"])
    # the same tokens as the camera input give the same numbers (a sanity check)
    assert res["forecast"]["camera"] == res["forecast"]["3d-occ"]
    l2 = res["planning"]["3d-occ"]["l2"]["single"]
    assert set(l2) == {"2", "4", "6"} and all(v >= 0 for v in l2.values())
    # the tables can be rebuilt from the JSON alone (string step keys and all)
    from rwref.world.evaluate import format_tables
    assert format_tables(res, {"3d-occ": "3D-Occ", "camera": "Camera"}).strip() == text.strip()


def test_tokens_of_another_tokenizer_are_refused(pipeline, tmp_path, capsys):
    from rwref.core.atomic import atomic_savez
    from rwref.core.checkpoint import save_checkpoint
    from rwref.world.model import WorldModel, WorldModelSpec
    from rwref.world.run_files import run_meta
    from rwref.world.tokens_io import TokenSet
    data, tokens, _ = pipeline
    run = tmp_path / "run"
    run.mkdir()
    # a run made on `tokens` (an untrained model: no need to train for this check)
    ts = TokenSet.load(tokens)
    spec = WorldModelSpec.from_preset("smoke")
    model = WorldModel(np.random.default_rng(0), ts.codebooks, spec)
    save_checkpoint(str(run / "checkpoint.npz"), dict(model.params), None,
                    run_meta(ts, "smoke", spec))
    run = str(run)
    # the same files with other codebooks: another tokenizer
    other = tmp_path / "other_tokens"
    other.mkdir()
    for name in os.listdir(tokens):
        if name.endswith(".npz"):
            with np.load(os.path.join(tokens, name)) as f:
                arrays = {k: f[k] for k in f.files}
            arrays["codebooks"] = arrays["codebooks"] + 1.0
            atomic_savez(str(other / name), **arrays)
    for argv in (["train", "world", "--tokens", str(other), "--data", data, "--preset", "smoke",
                  "--out", run, "--steps", "2", "--no-progress"],
                 ["eval", "world", "--checkpoint", run, "--tokens", str(other), "--data", data,
                  "--out-md", str(tmp_path / "r.md"), "--no-progress"]):
        rc, _, err = _run(argv, capsys)
        assert rc == 2
        assert "another tokenizer" in err and "codebook_hash" in err and "rwref tokens export" in err


def test_short_scenes_missing_tokens_and_bad_args(pipeline, tmp_path, capsys):
    data, tokens, base = pipeline
    short = _dataset(tmp_path / "short", 4)
    rc, _, err = _run(["train", "world", "--tokens", tokens, "--data", short, "--preset", "smoke",
                       "--out", str(tmp_path / "r"), "--no-progress"], capsys)
    assert rc == 2 and "history + future" in err and "rwref data synth" in err
    rc, _, err = _run(["train", "world", "--tokens", str(tmp_path / "nope"), "--data", data,
                       "--out", str(tmp_path / "r"), "--preset", "smoke"], capsys)
    assert rc == 2 and "rwref tokens export" in err
    rc, _, err = _run(["train", "world", "--tokens", tokens, "--data", data, "--preset", "tiny",
                       "--out", str(tmp_path / "r")], capsys)
    assert rc == 2 and "trained at preset 'smoke'" in err and "--preset smoke" in err
    rc, _, err = _run(["train", "world", "--tokens", tokens, "--data", data, "--preset", "smoke",
                       "--out", str(tmp_path / "r"), "--steps", "0"], capsys)
    assert rc == 2 and "--steps" in err
    rc, _, err = _run(["eval", "world", "--checkpoint", str(base / "vae"), "--tokens", tokens,
                       "--data", data, "--out-md", str(tmp_path / "r.md")], capsys)
    assert rc == 2 and "not a world-model checkpoint" in err


def test_token_set_lookup(pipeline):
    from rwref.world.tokens_io import TokenSet
    data, tokens, _ = pipeline
    ts = TokenSet.load(tokens)
    assert ts.variant == "amvae" and ts.codebooks.shape[0] == 2 and ts.latent_hw == (25, 25)
    scene = sorted(ts.scenes)[0]
    frames = ts.frames(ts.scene_tokens[scene][3:5])
    np.testing.assert_array_equal(frames, ts.scenes[scene][3:5])
    with pytest.raises(ValueError, match="no tokens for 1"):
        ts.frames(["not-a-sample"])


@pytest.mark.slow
def test_sigint_resume_is_bitwise_exact(pipeline, tmp_path):
    """Real SIGINTs into `rwref train world`, then the same command again: the final
    checkpoint equals an uninterrupted run's bit for bit (same machine)."""
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir))
    from _sigint import assert_same_checkpoint, sigint_resume_run, uninterrupted_run
    data, tokens, _ = pipeline

    def command(out):
        return [sys.executable, "-m", "rwref.cli", "train", "world", "--tokens", tokens,
                "--data", data, "--preset", "smoke", "--out", str(out), "--steps", "60",
                "--checkpoint-every", "7", "--no-progress"]

    uninterrupted_run(command, tmp_path)
    assert sigint_resume_run(command(tmp_path / "cut"), tmp_path / "cut") >= 1
    names = [n for n in os.listdir(tmp_path / "full") if n.endswith(".npz")]
    assert names
    for name in names:
        assert_same_checkpoint(tmp_path / "cut" / name, tmp_path / "full" / name)


@pytest.mark.parametrize("damage", ["zero bytes", "pickled", "meta not JSON", "another model's"])
def test_damaged_world_checkpoints_are_named(pipeline, damage, tmp_path, capsys):
    from _damage import DAMAGED_CHECKPOINTS, write_damaged_checkpoint
    data, tokens, _ = pipeline
    run = tmp_path / "run"
    run.mkdir()
    ck = run / "checkpoint.npz"
    write_damaged_checkpoint(ck, damage)
    before = ck.read_bytes()
    for argv in (["eval", "world", "--checkpoint", str(run), "--tokens", tokens, "--data", data,
                  "--out-md", str(tmp_path / "w.md")],
                 ["train", "world", "--tokens", tokens, "--data", data, "--preset", "smoke",
                  "--out", str(run), "--steps", "2", "--no-progress"]):
        rc, _, err = _run(argv, capsys)
        assert rc == 2 and f"error: checkpoint {ck}" in err, err
        assert DAMAGED_CHECKPOINTS[damage] in err and "Traceback" not in err
        assert ck.read_bytes() == before and sorted(os.listdir(run)) == ["checkpoint.npz"]
    assert not (tmp_path / "w.md").exists()
