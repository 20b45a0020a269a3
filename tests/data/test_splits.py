"""The train / val / test split: generation, annotations.json, every reader."""

import json
import os

import pytest

from _handmade import handmade_preset, make_recordings

from rwref.config import get_preset
from rwref.data.cli import synth_split
from rwref.data.dataset import TinyDataset
from rwref.data.occ3d import read_annotations, validate_annotations
from rwref.data.splits import report_split, split_lists, split_scenes
from rwref.data.writers import write_dataset


def test_synth_split_takes_test_from_the_end_and_keeps_train_and_val():
    names = [f"s{i:02d}" for i in range(12)]
    split = synth_split(names, 2, 2)
    assert split == {"train": names[:8], "val": names[8:10], "test": names[10:]}
    # the first ten scenes are split exactly as a ten-scene set without test scenes was
    assert synth_split(names[:10], 2) == {"train": names[:8], "val": names[8:10]}
    # at least one scene stays train: test first, then val, give way
    assert synth_split(names[:2], 2, 2) == {"train": names[:1], "val": [], "test": names[1:2]}
    assert synth_split(names[:1], 2, 2) == {"train": names[:1], "val": []}


def test_presets_split_as_documented():
    tiny = get_preset("tiny").data
    assert (tiny.num_scenes - tiny.val_scenes - tiny.test_scenes, tiny.val_scenes,
            tiny.test_scenes) == (8, 2, 2)
    assert get_preset("smoke").data.test_scenes == 0   # the committed smoke set: train and val


@pytest.fixture(scope="module")
def three_way(tmp_path_factory):
    recs = make_recordings(seed=3, n_scenes=3, n_keyframes=2)
    names = [r.name for r in recs]
    root = tmp_path_factory.mktemp("split3") / "ds"
    write_dataset(recs, root, split={"train": names[:1], "val": names[1:2], "test": names[2:]})
    return str(root), names


def test_a_test_split_is_written_and_read_back(three_way):
    root, names = three_way
    ann = read_annotations(os.path.join(root, "annotations.json"))
    assert list(ann)[:3] == ["train_split", "val_split", "test_split"]
    assert split_lists(ann) == {"train": names[:1], "val": names[1:2], "test": names[2:]}
    assert split_scenes(ann, "all") == names
    assert report_split(ann) == "test"
    manifest = json.load(open(os.path.join(root, "rwref_manifest.json")))
    assert manifest["split"]["test"] == names[2:]
    preset = handmade_preset()
    sizes = {s: len(TinyDataset(root, preset, s)) for s in ("train", "val", "test", "all")}
    assert sizes == {"train": 2, "val": 2, "test": 2, "all": 6}
    assert TinyDataset(root, preset, "test").scene_names == names[2:]


def test_a_train_val_set_has_no_test_key_and_refuses_test(handmade_root):
    ann = read_annotations(os.path.join(handmade_root, "annotations.json"))
    assert "test_split" not in ann      # the Occ3D layout, byte for byte
    assert report_split(ann) == "val"
    with pytest.raises(ValueError, match="no test split"):
        split_scenes(ann, "test")
    with pytest.raises(ValueError, match="no test split"):
        TinyDataset(handmade_root, handmade_preset(), "test")


def test_bad_split_names_and_lists_are_named(tmp_path):
    with pytest.raises(ValueError, match="'train', 'val', 'test', 'all'"):
        split_scenes({"train_split": [], "val_split": []}, "validation")
    recs = make_recordings(seed=4, n_scenes=2, n_keyframes=2)
    names = [r.name for r in recs]
    with pytest.raises(ValueError, match="unknown keys"):
        write_dataset(recs, tmp_path / "a", split={"train": names, "holdout": []})
    with pytest.raises(ValueError, match="listed twice"):
        write_dataset(make_recordings(seed=4, n_scenes=2, n_keyframes=2), tmp_path / "b",
                      split={"train": names, "test": names[1:]})
    assert os.listdir(tmp_path) == []       # a refused split leaves no partial set
    ann = {"train_split": [], "val_split": [], "test_split": ["ghost"], "scene_infos": {}}
    with pytest.raises(ValueError, match="test_split lists scene 'ghost'"):
        validate_annotations(ann)
    with pytest.raises(ValueError, match="test_split must be a list"):
        validate_annotations({**ann, "test_split": "ghost"})
