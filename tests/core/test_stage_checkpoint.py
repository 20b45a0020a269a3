"""The one checkpoint loader of the three stages (``rwref.core.stage_checkpoint``) through
its three wrappers: a round trip each, and a clear error for a missing file, another
stage's checkpoint, a missing or bad meta key and mismatched parameter shapes."""

from dataclasses import replace

import numpy as np
import pytest

from rwref.amvae.model import SceneTokenizer
from rwref.amvae.run_files import load_tokenizer
from rwref.amvae.tokenizer_config import TokenizerConfig
from rwref.img2occ.model import Img2Occ
from rwref.img2occ.run_files import load_img2occ
from rwref.img2occ.toy import toy_spec
from rwref.core.checkpoint import save_checkpoint
from rwref.world.model import WorldModel, WorldModelSpec
from rwref.world.run_files import load_world_model
from rwref.world.tokens_io import TokenSet

IMG2OCC = toy_spec()
VAE = TokenizerConfig(grid=(8, 8, 2), embed_dim=2, channels=(2, 2), downsample=2, code_dim=2,
                      codebook_size=4, groups=2, norm_groups=2)
WORLD = WorldModelSpec(dim=8, heads=2, blocks_per_scale=1, num_scales=2, ffn_mult=1,
                       max_frames=4)


def _tokens():
    cb = np.random.default_rng(1).standard_normal((2, 4, 2)).astype(np.float32)
    return TokenSet("tokens", "amvae", cb, {"s": np.zeros((3, 2, 4, 4), np.int16)},
                    {"s": ["a", "b", "c"]})


def _img2occ(rng, spec=IMG2OCC):
    return Img2Occ(rng, spec), {"model": "img2occ", "preset": "smoke", "spec": spec.to_meta()}


def _vae(rng, cfg=VAE):
    return SceneTokenizer(rng, cfg, "amvae"), {"model": "vae", "variant": "amvae",
                                               "preset": "smoke", "tokenizer": cfg.to_meta()}


def _world(rng, spec=WORLD):
    tokens = _tokens()
    return WorldModel(rng, tokens.codebooks, spec), {"model": "world", "preset": "smoke",
                                                      "tokenizer": tokens.fingerprint(),
                                                      "spec": spec.to_meta()}


STAGES = {   # name -> (make a model and its meta, load a checkpoint, spec key, a smaller spec)
    "img2occ": (_img2occ, load_img2occ, "spec", replace(IMG2OCC, vox_channels=3)),
    "vae": (_vae, load_tokenizer, "tokenizer", replace(VAE, code_dim=3)),
    "world": (_world, lambda p: load_world_model(p, _tokens()), "spec", replace(WORLD, dim=6)),
}
TITLES = {"img2occ": "an Img2Occ", "vae": "a tokenizer", "world": "a world-model"}
COMMANDS = {"img2occ": "rwref train img2occ", "vae": "rwref train vae",
            "world": "rwref train world"}


def _save(path, stage, spec=None):
    make = STAGES[stage][0]
    model, meta = make(np.random.default_rng(3)) if spec is None else \
        make(np.random.default_rng(3), spec)
    save_checkpoint(path, dict(model.params), meta=meta)
    return model, meta


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_round_trip(stage, tmp_path):
    path = tmp_path / "checkpoint.npz"
    model, meta = _save(path, stage)
    loaded, got = STAGES[stage][1](path)
    spec = loaded.cfg if stage == "vae" else loaded.spec
    assert got == meta and spec == {"img2occ": IMG2OCC, "vae": VAE, "world": WORLD}[stage]
    assert set(loaded.params) == set(model.params)
    for name, value in model.params.items():
        np.testing.assert_array_equal(loaded.params[name], value, err_msg=name)


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_missing_file_names_the_file_and_the_command(stage, tmp_path):
    path = tmp_path / "nope.npz"
    with pytest.raises(FileNotFoundError, match=f"checkpoint {path}: no such file") as err:
        STAGES[stage][1](path)
    assert COMMANDS[stage] in str(err.value)


@pytest.mark.parametrize("other", sorted(STAGES))
@pytest.mark.parametrize("stage", sorted(STAGES))
def test_another_stages_checkpoint_is_refused(stage, other, tmp_path):
    if stage == other:
        return
    path = tmp_path / "checkpoint.npz"
    _save(path, other)
    with pytest.raises(ValueError, match=f"checkpoint {path} is not {TITLES[stage]} checkpoint "
                                         f"\\(model='{other}'\\)") as err:
        STAGES[stage][1](path)
    assert COMMANDS[stage] in str(err.value)


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_a_missing_spec_key_is_named(stage, tmp_path):
    make, load, key, _ = STAGES[stage]
    model, meta = make(np.random.default_rng(0))
    field = next(iter(meta[key]))
    del meta[key][field]
    path = tmp_path / "checkpoint.npz"
    save_checkpoint(path, dict(model.params), meta=meta)
    with pytest.raises(ValueError, match=f"checkpoint {path}: .* lacks key '{field}'"):
        load(path)
    del meta[key]
    save_checkpoint(path, dict(model.params), meta=meta)
    with pytest.raises(ValueError, match=f"checkpoint {path}: the meta lacks key '{key}'"):
        load(path)


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_a_bad_spec_value_is_named(stage, tmp_path):
    make, load, key, _ = STAGES[stage]
    model, meta = make(np.random.default_rng(0))
    field = next(iter(meta[key]))
    meta[key][field] = "wide"
    path = tmp_path / "checkpoint.npz"
    save_checkpoint(path, dict(model.params), meta=meta)
    with pytest.raises(ValueError, match=f"checkpoint {path}: .*'{field}' must be"):
        load(path)


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_mismatched_parameter_shapes_are_listed(stage, tmp_path):
    """The parameters of one spec under the meta of another: every mismatch is named."""
    make, load, key, smaller = STAGES[stage]
    model, _ = make(np.random.default_rng(0), smaller)
    _, meta = make(np.random.default_rng(0))
    path = tmp_path / "checkpoint.npz"
    save_checkpoint(path, dict(model.params), meta=meta)
    with pytest.raises(ValueError, match=f"checkpoint {path} does not match the expected "
                                         "parameters") as err:
        load(path)
    assert "in the file, expected" in str(err.value)


def test_the_tokenizer_variant_and_the_world_models_tokens_are_checked(tmp_path):
    path = tmp_path / "vae.npz"
    _save(path, "vae")
    with pytest.raises(ValueError, match="trained as variant 'amvae', but variant 'vqvae'"):
        load_tokenizer(path, "vqvae")
    path = tmp_path / "world.npz"
    _save(path, "world")
    other = _tokens()
    other.codebooks = other.codebooks + 1.0
    with pytest.raises(ValueError, match="another tokenizer.*codebook_hash"):
        load_world_model(path, other)
