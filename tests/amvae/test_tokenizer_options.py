"""``--encoder 2d|3d`` and ``--trunks shared|separate`` through the config, the checkpoint's
meta and ``rwref train vae``: round trips, checkpoints from before the options, bad values."""

import argparse
import json
from dataclasses import replace

import numpy as np
import pytest

from rwref.amvae import cli as vae_cli
from rwref.amvae import train as vae_train
from rwref.amvae.data import OccupancySet
from rwref.amvae.model import SceneTokenizer
from rwref.amvae.tokenizer_config import TokenizerConfig
from rwref.amvae.toy import toy_scene
from rwref.amvae.run_files import MODEL_TAG, load_tokenizer
from rwref.amvae.train import _check_resumable
from rwref.config import get_preset
from rwref.core.checkpoint import save_checkpoint

SMALL = TokenizerConfig(grid=(8, 8, 2), embed_dim=2, channels=(2, 2), downsample=2, code_dim=2,
                        codebook_size=4, groups=2, norm_groups=2)


def _save(path, model, tokenizer_meta):
    meta = {"model": MODEL_TAG, "variant": model.variant.name, "preset": "smoke",
            "tokenizer": tokenizer_meta}
    save_checkpoint(path, dict(model.params), meta=meta)


def _occ():
    return toy_scene(np.random.default_rng(0), SMALL.grid)[None]


def test_checkpoint_round_trip_keeps_encoder_and_trunks(tmp_path):
    cfg = replace(SMALL, encoder="3d", trunks="separate")
    model = SceneTokenizer(np.random.default_rng(5), cfg, "amvae")
    _save(tmp_path / "ckpt.npz", model, cfg.to_meta())
    loaded, meta = load_tokenizer(tmp_path / "ckpt.npz")
    assert meta["tokenizer"]["encoder"] == "3d" and meta["tokenizer"]["trunks"] == "separate"
    assert loaded.cfg == cfg
    assert set(loaded.params) == set(model.params)
    assert "enc_stem_air.conv1.W" in loaded.params and "dec_nair.conv_out.W" in loaded.params
    for k, v in model.params.items():
        np.testing.assert_array_equal(loaded.params[k], v)
    pred, idx = loaded.reconstruct(_occ())
    np.testing.assert_array_equal(pred, model.reconstruct(_occ())[0])
    np.testing.assert_array_equal(loaded.decode_indices(idx), pred)   # tokens alone give o^


def test_checkpoint_without_the_options_loads_as_2d_shared(tmp_path):
    """A checkpoint written before the options existed was a 2D encoder with one trunk."""
    model = SceneTokenizer(np.random.default_rng(6), SMALL, "amvae")
    old = SMALL.to_meta()
    del old["encoder"], old["trunks"]
    _save(tmp_path / "old.npz", model, old)
    loaded, _ = load_tokenizer(tmp_path / "old.npz")
    assert loaded.cfg.encoder == "2d" and loaded.cfg.trunks == "shared"
    assert set(loaded.params) == set(model.params)
    np.testing.assert_array_equal(loaded.reconstruct(_occ())[0], model.reconstruct(_occ())[0])
    # resuming it as a 3D run is refused, naming the option
    with pytest.raises(ValueError, match=r"encoder=2d \(this run: 3d\)"):
        _check_resumable(str(tmp_path / "old.npz"), "amvae", "smoke", replace(SMALL, encoder="3d"))


def _parser():
    """The ``rwref`` parser with only the tokenizer's commands (``rwref.amvae.cli.register``)."""
    parser = argparse.ArgumentParser(prog="rwref")
    sub = parser.add_subparsers(dest="command")
    groups = {verb: sub.add_parser(verb).add_subparsers(dest=f"{verb}_target")
              for verb in ("train", "eval")}
    vae_cli.register(sub, groups)
    return parser


def _run(argv):
    args = _parser().parse_args(argv)
    return args.func(args)


@pytest.fixture
def smoke_train_set(monkeypatch):
    """Two toy grids at the smoke preset's size in place of a data set folder."""
    grid = get_preset("smoke").grid.shape
    rng = np.random.default_rng(0)
    occ = np.stack([toy_scene(rng, grid) for _ in range(2)])
    data = OccupancySet(occ, np.ones_like(occ), ["toy", "toy"], ["t0", "t1"])
    monkeypatch.setattr(vae_train, "load_occupancy", lambda root, preset, split: data)
    return data


def test_train_vae_flags_reach_the_checkpoint(tmp_path, smoke_train_set, capsys):
    out = tmp_path / "run"
    argv = ["train", "vae", "--data", "unused", "--preset", "smoke", "--variant", "amvae",
            "--encoder", "3d", "--trunks", "separate", "--out", str(out), "--steps", "1",
            "--batch", "1", "--no-progress"]
    assert _run(argv) == 0
    assert "3d encoder, separate trunks" in capsys.readouterr().out
    model, meta = load_tokenizer(out / "checkpoint.npz")
    assert model.cfg.encoder == "3d" and model.cfg.trunks == "separate"
    assert meta["tokenizer"]["encoder"] == "3d" and meta["tokenizer"]["trunks"] == "separate"
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["parameter_counts"]["total"] == model.num_params()
    assert metrics["parameter_counts"]["encoder_stems"] > 0
    # resuming the run with another encoder is refused, naming the option
    assert _run([a if a != "3d" else "2d" for a in argv]) == 2
    assert "encoder=3d (this run: 2d)" in capsys.readouterr().err


def test_train_vae_refuses_bad_option_values(tmp_path, smoke_train_set, capsys):
    base = ["train", "vae", "--data", "unused", "--preset", "smoke", "--steps", "1",
            "--no-progress"]
    with pytest.raises(SystemExit) as exc:
        _parser().parse_args(base + ["--out", str(tmp_path / "a"), "--encoder", "4d"])
    assert exc.value.code == 2
    assert "--encoder: invalid choice: '4d'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _parser().parse_args(base + ["--out", str(tmp_path / "a"), "--trunks", "two"])
    assert "--trunks: invalid choice: 'two'" in capsys.readouterr().err
    # separate trunks on a one-pass variant: a clear error, and no run folder left behind
    out = tmp_path / "b"
    assert _run(base + ["--out", str(out), "--variant", "vqvae", "--trunks", "separate"]) == 2
    err = capsys.readouterr().err
    assert "trunks='separate'" in err and "'vqvae' has no air mask" in err
    assert not out.exists()
