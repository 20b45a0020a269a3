"""The one spec interface of the three stages (``rwref.core.spec``): from_preset, to_meta,
from_meta; round trips, and a ValueError naming the key for every kind of bad meta."""

import json
from dataclasses import dataclass

import pytest

from rwref.amvae.tokenizer_config import TokenizerConfig
from rwref.config import PRESETS, get_preset
from rwref.core.spec import spec_from_meta, spec_to_meta, spec_with_overrides
from rwref.img2occ.model import ModelSpec
from rwref.world.model import WorldModelSpec

SPECS = {"img2occ": ModelSpec, "amvae": TokenizerConfig, "world": WorldModelSpec}


@pytest.mark.parametrize("preset", sorted(PRESETS))
@pytest.mark.parametrize("stage", sorted(SPECS))
def test_round_trip_through_json_is_equal(stage, preset):
    cls = SPECS[stage]
    spec = cls.from_preset(get_preset(preset))
    assert cls.from_preset(preset) == spec                    # a name or the Preset
    meta = spec.to_meta()
    assert json.loads(json.dumps(meta)) == meta               # JSON-able as it is
    assert cls.from_meta(json.loads(json.dumps(meta))) == spec
    assert list(meta) == list(cls.__dataclass_fields__)      # every field, in order


def test_from_preset_takes_the_preset_sizes_and_overrides():
    tiny = get_preset("tiny")
    spec = ModelSpec.from_preset(tiny)
    assert spec.feat_channels == tiny.img2occ.feat_channels and spec.image_hw == (96, 176)
    assert spec.grid.shape == (100, 100, 8)
    assert ModelSpec.from_preset(tiny, depth_bins=12).depth_bins == 12
    w = WorldModelSpec.from_preset(tiny)
    assert w.max_frames == tiny.data.history + tiny.data.future - 1 and w.dim == tiny.world.dim
    assert WorldModelSpec.from_preset(tiny, kernel="numpy").kernel == "numpy"
    t = TokenizerConfig.from_preset(tiny, latent_channels=64, downsample=2)
    assert (t.grid, t.code_dim, t.downsample) == ((100, 100, 8), 32, 2)


@pytest.mark.parametrize("stage", sorted(SPECS))
def test_unknown_override_is_named(stage):
    with pytest.raises(ValueError, match="unknown override key 'not_a_field'"):
        SPECS[stage].from_preset("smoke", not_a_field=1)


@pytest.mark.parametrize("stage,key", [("img2occ", "vox_channels"), ("amvae", "codebook_size"),
                                       ("world", "heads")])
def test_a_missing_key_is_named(stage, key):
    cls = SPECS[stage]
    meta = cls.from_preset("smoke").to_meta()
    del meta[key]
    with pytest.raises(ValueError, match=f"lacks key '{key}'"):
        cls.from_meta(meta)


@pytest.mark.parametrize("stage", sorted(SPECS))
def test_an_unknown_key_is_named(stage):
    cls = SPECS[stage]
    meta = {**cls.from_preset("smoke").to_meta(), "widht": 3}
    with pytest.raises(ValueError, match="unknown key 'widht'"):
        cls.from_meta(meta)


@pytest.mark.parametrize("stage,key,value,words", [
    ("img2occ", "feat_channels", "8", "'feat_channels' must be an integer"),
    ("img2occ", "image_hw", 36, "'image_hw' must be a list of numbers"),
    ("img2occ", "voxel_size", True, "'voxel_size' must be a number"),
    ("amvae", "attention", 0, "'attention' must be true or false"),
    ("amvae", "grid", [50, "50", 4], "'grid' must be a list of numbers"),
    ("amvae", "groups", True, "'groups' must be an integer"),
    ("world", "kernel", 1, "'kernel' must be a string"),
    ("world", "dim", 16.0, "'dim' must be an integer"),
])
def test_a_value_of_the_wrong_type_is_named(stage, key, value, words):
    cls = SPECS[stage]
    meta = {**cls.from_preset("smoke").to_meta(), key: value}
    with pytest.raises(ValueError, match=words):
        cls.from_meta(meta)


@pytest.mark.parametrize("stage,key,value,words", [
    ("img2occ", "depth_bins", 0, "depth_bins must be >= 1"),
    ("img2occ", "range_max", [40.0, 40.0], "range_min / range_max"),
    ("amvae", "downsample", 3, "downsample must be a power of two"),
    ("amvae", "encoder", "4d", "encoder must be one of"),
    ("world", "heads", 3, "not divisible by heads=3"),
    ("world", "kernel", "cuda", "kernel must be one of"),
])
def test_a_bad_value_is_named(stage, key, value, words):
    cls = SPECS[stage]
    meta = {**cls.from_preset("smoke").to_meta(), key: value}
    with pytest.raises(ValueError, match=words):
        cls.from_meta(meta)


def test_meta_that_is_not_a_dict():
    with pytest.raises(ValueError, match="world model spec: expected a dict"):
        WorldModelSpec.from_meta([1, 2])


def test_tokenizer_metas_from_before_the_options_load_with_the_old_behaviour():
    meta = TokenizerConfig.from_preset("smoke").to_meta()
    for key in ("nair_target", "encoder", "trunks"):
        del meta[key]
    cfg = TokenizerConfig.from_meta(meta)
    assert (cfg.nair_target, cfg.encoder, cfg.trunks) == ("all", "2d", "shared")


@dataclass(frozen=True)
class _Toy:
    size: int
    shape: tuple = (1, 2)
    name: str = "a"


def test_the_helper_on_any_dataclass():
    toy = _Toy(3, (4, 5), "b")
    assert spec_to_meta(toy) == {"size": 3, "shape": [4, 5], "name": "b"}
    assert spec_from_meta(_Toy, spec_to_meta(toy), "toy") == toy
    # a default is not a value the meta may leave out: only ``legacy`` fills keys in
    with pytest.raises(ValueError, match="toy: lacks keys 'shape', 'name'"):
        spec_from_meta(_Toy, {"size": 3}, "toy")
    assert spec_from_meta(_Toy, {"size": 3}, "toy", legacy={"shape": [1], "name": "z"}) == \
        _Toy(3, (1,), "z")
    assert spec_with_overrides(toy, {"size": 7}, "toy") == _Toy(7, (4, 5), "b")
    assert spec_with_overrides(toy, {}, "toy") is toy
