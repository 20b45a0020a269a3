import json
import os
import shutil
import sys
import types

import numpy as np
import pytest
from _handmade import handmade_preset, make_recording

from rwref.cli import main
from rwref.data.cli import synth_split
from rwref.data.convert import convert_dataset
from rwref.data.dataset import TinyDataset
from rwref.data.labels2d import labels2d_path


def _split_real_layout(root, tmp_path):
    """Our data set as two 'downloads': a nuScenes root and an Occ3D folder."""
    nus, occ = tmp_path / "nuscenes", tmp_path / "occ3d"
    for d in ("v1.0-mini", "samples", "lidarseg", "maps"):
        shutil.copytree(os.path.join(root, d), nus / d)
    shutil.copytree(os.path.join(root, "gts"), occ / "gts")
    shutil.copy(os.path.join(root, "annotations.json"), occ / "annotations.json")
    return str(nus), str(occ)


def test_info(handmade_root, capsys):
    assert main(["data", "info", handmade_root]) == 0
    out = capsys.readouterr().out
    assert "2 scenes, 8 samples" in out
    assert "train: 1 scenes, 4 samples" in out and "val: 1 scenes, 4 samples" in out
    assert "driveable_surface" in out and "free" in out


def test_info_on_missing_dir(tmp_path, capsys):
    assert main(["data", "info", str(tmp_path / "nope")]) == 2
    assert "nope" in capsys.readouterr().err


@pytest.mark.parametrize("mode", ["symlink", "copy"])
def test_convert_roundtrip(handmade_root, tmp_path, mode):
    nus, occ = _split_real_layout(handmade_root, tmp_path)
    preset = handmade_preset()
    out = convert_dataset(nus, occ, tmp_path / "out", preset, mode=mode)
    a = TinyDataset(out, preset, "all", labels2d="cache")
    b = TinyDataset(handmade_root, preset, "all")
    assert len(a) == len(b) == 8
    for i in (0, 5):
        sa, sb = a[i], b[i]
        np.testing.assert_array_equal(sa.images, sb.images)
        np.testing.assert_array_equal(sa.depth2d, sb.depth2d)
        np.testing.assert_array_equal(sa.occ, sb.occ)
    lidar = os.path.join(out, a.db.path(a.lidar_sample_data(0))[len(out) + 1:])
    assert os.path.islink(lidar) == (mode == "symlink")
    assert json.load(open(os.path.join(out, "rwref_manifest.json")))["source"]["kind"] == "converted"


def test_convert_cli_and_validation(handmade_root, tmp_path, capsys):
    nus, occ = _split_real_layout(handmade_root, tmp_path)
    out = str(tmp_path / "out")
    assert main(["data", "convert", "--nuscenes", nus, "--occ3d", occ, "--out", out,
                 "--preset", "smoke"]) == 0
    tok = TinyDataset(out, handmade_preset()).index[0][2].token
    assert os.path.isfile(labels2d_path(out, (36, 64), tok))
    assert main(["data", "convert", "--nuscenes", nus, "--occ3d", occ, "--out", out]) == 2
    assert "exists" in capsys.readouterr().err
    # a missing Occ3D file is found before anything is written
    gts = os.path.join(occ, "gts", "scene-0002")
    os.remove(os.path.join(gts, sorted(os.listdir(gts))[0], "labels.npz"))
    assert main(["data", "convert", "--nuscenes", nus, "--occ3d", occ, "--out", out + "2"]) == 2
    assert "Occ3D labels file not found" in capsys.readouterr().err
    assert not os.path.exists(out + "2")
    assert sorted(os.listdir(tmp_path)) == ["nuscenes", "occ3d", "out"]


def test_convert_unknown_scene(handmade_root, tmp_path):
    nus, occ = _split_real_layout(handmade_root, tmp_path)
    ann = json.load(open(os.path.join(occ, "annotations.json")))
    ann["val_split"].append("scene-0042")
    ann["scene_infos"]["scene-0042"] = {}
    json.dump(ann, open(os.path.join(occ, "annotations.json"), "w"))
    with pytest.raises(ValueError, match="lists scene 'scene-0042'"):
        convert_dataset(nus, occ, tmp_path / "out", handmade_preset())
    out = convert_dataset(nus, occ, tmp_path / "out", handmade_preset(), skip_missing_scenes=True)
    kept = json.load(open(os.path.join(out, "annotations.json")))
    assert kept["val_split"] == ["scene-0002"] and "scene-0042" not in kept["scene_infos"]
    assert len(TinyDataset(out, handmade_preset(), "all")) == 8


def test_labels2d_command(handmade_root, tmp_path, capsys):
    root = tmp_path / "c"
    shutil.copytree(handmade_root, root, symlinks=True)
    assert main(["data", "labels2d", str(root), "--preset", "smoke"]) == 0
    assert "wrote 8 label files at 36x64" in capsys.readouterr().out
    assert len(os.listdir(root / "labels2d" / "36x64")) == 8


def test_synth_split():
    names = [f"s{i}" for i in range(5)]
    assert synth_split(names, 2) == {"train": names[:3], "val": names[3:]}
    assert synth_split(names[:1], 2) == {"train": names[:1], "val": []}


def _fake_world(monkeypatch, fail_at=None):
    mod = types.ModuleType("rwref.data.synth.generate")

    def generate_scene(preset, seed, scene_index):
        if scene_index == fail_at:
            raise RuntimeError("world crashed")
        rng = np.random.default_rng([seed, scene_index])
        return make_recording(f"scene-{scene_index + 1:04d}", 2, rng, hw=preset.images.hw,
                              n_points=50)
    mod.generate_scene = generate_scene
    monkeypatch.setitem(sys.modules, "rwref.data.synth.generate", mod)


def test_synth_with_a_stand_in_world(tmp_path, monkeypatch, capsys):
    _fake_world(monkeypatch)
    out = str(tmp_path / "syn")
    assert main(["data", "synth", "--preset", "smoke", "--out", out, "--seed", "3",
                 "--scenes", "3"]) == 0
    man = json.load(open(os.path.join(out, "rwref_manifest.json")))
    assert man["split"] == {"train": ["scene-0001", "scene-0002"], "val": ["scene-0003"]}
    assert man["source"] == {"kind": "synthetic", "preset": "smoke", "seed": 3, "scenes": 3}
    assert man["labels2d_hw"] == [[36, 64]]
    tok = TinyDataset(out, handmade_preset(hw=(36, 64)), "val").index[0][2].token
    assert os.path.isfile(labels2d_path(out, (36, 64), tok))
    assert main(["data", "synth", "--preset", "smoke", "--out", out, "--scenes", "1"]) == 2


def test_synth_crash_leaves_nothing(tmp_path, monkeypatch):
    _fake_world(monkeypatch, fail_at=1)
    with pytest.raises(RuntimeError, match="world crashed"):
        main(["data", "synth", "--preset", "smoke", "--out", str(tmp_path / "syn"), "--scenes", "2"])
    assert os.listdir(tmp_path) == []


def test_checksum_command(handmade_root, tmp_path, capsys):
    sums = tmp_path / "sums.sha256"
    assert main(["data", "checksum", handmade_root, "--write", str(sums)]) == 0
    lines = sums.read_text().splitlines()
    assert any(line.endswith("  v1.0-mini/scene.json") for line in lines)
    assert not any("  imgs/" in line for line in lines)          # the symlink is skipped
    assert main(["data", "checksum", handmade_root, "--check", str(sums)]) == 0
    copy = tmp_path / "c"
    shutil.copytree(handmade_root, copy, symlinks=True)
    (copy / "v1.0-mini" / "log.json").write_text("[]\n")
    capsys.readouterr()
    assert main(["data", "checksum", str(copy), "--check", str(sums)]) == 1
    assert "changed: v1.0-mini/log.json" in capsys.readouterr().out
