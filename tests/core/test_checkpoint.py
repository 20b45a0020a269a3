"""Tests for rwref.core.checkpoint (npz checkpoints without pickle, atomic writes)."""

import os

import numpy as np
import pytest

from rwref.core.checkpoint import load_checkpoint, save_checkpoint
from rwref.nn.optim import AdamW


@pytest.fixture
def model(rng):
    params = {"enc.W": rng.standard_normal((4, 3)).astype(np.float32),
              "enc.b": rng.standard_normal(4).astype(np.float32),
              "head.W": rng.standard_normal((2, 4))}
    opt = AdamW(params, lr=0.01)
    opt.step({k: rng.standard_normal(v.shape) for k, v in params.items()})
    return params, opt


def _leftovers(folder):
    return [f for f in os.listdir(folder) if f.endswith(".tmp")]


def test_round_trip_is_bitwise(tmp_path, model):
    params, opt = model
    meta = {"step": 12, "preset": "smoke", "losses": [0.5, 0.25], "nested": {"lr": 1e-3},
            "flag": True, "none": None}
    path = tmp_path / "ck.npz"
    save_checkpoint(path, params, opt.state_dict(), meta)
    got_params, got_optim, got_meta = load_checkpoint(path, expected_params=params)
    assert got_meta == meta
    assert sorted(got_params) == sorted(params)
    for k, v in params.items():
        assert got_params[k].dtype == v.dtype and got_params[k].tobytes() == v.tobytes()
    state = opt.state_dict()
    assert sorted(got_optim) == sorted(state)
    for k, v in state.items():
        assert got_optim[k].dtype == v.dtype and got_optim[k].shape == v.shape
        assert got_optim[k].tobytes() == v.tobytes()
    opt2 = AdamW({k: v.copy() for k, v in got_params.items()})
    opt2.load_state_dict(got_optim)                      # the optimiser accepts it back
    assert int(opt2.t) == 1
    # Stored without pickle: plain np.load with allow_pickle=False reads every member.
    with np.load(path, allow_pickle=False) as f:
        assert "param.enc.W" in f.files and "optim.adamw.m.enc.W" in f.files
        assert f["meta"].dtype == np.uint8


def test_no_meta_and_no_optimizer(tmp_path, rng):
    path = tmp_path / "p.npz"
    save_checkpoint(path, {"w": rng.standard_normal(3)})
    params, optim, meta = load_checkpoint(path)
    assert optim == {} and meta == {} and params["w"].shape == (3,)


def test_truncated_file_raises_naming_the_file(tmp_path, model):
    path = tmp_path / "ck.npz"
    save_checkpoint(path, model[0], model[1].state_dict())
    data = path.read_bytes()
    for cut in (0, 10, len(data) // 2, len(data) - 5):
        path.write_bytes(data[:cut])
        with pytest.raises(ValueError, match=f"checkpoint {path}: the file is truncated or corrupt"):
            load_checkpoint(path)


def test_corrupt_payload_is_caught_by_the_crc(tmp_path, model):
    path = tmp_path / "ck.npz"
    save_checkpoint(path, model[0])
    data = bytearray(path.read_bytes())
    offset = data.find(model[0]["enc.W"].tobytes())           # inside the stored weights
    assert offset > 0
    data[offset + 3] ^= 0x40
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="truncated or corrupt.*CRC"):
        load_checkpoint(path)


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        load_checkpoint(tmp_path / "nope.npz")


def test_renamed_key_is_named(tmp_path, model):
    params = model[0]
    renamed = {("enc.weight" if k == "enc.W" else k): v for k, v in params.items()}
    path = tmp_path / "ck.npz"
    save_checkpoint(path, renamed)
    with pytest.raises(ValueError) as info:
        load_checkpoint(path, expected_params=params)
    msg = str(info.value)
    assert str(path) in msg
    assert "missing key 'param.enc.W'" in msg
    assert "renamed? the file has 'param.enc.weight'" in msg
    assert "unexpected key 'param.enc.weight'" in msg


def test_wrong_shape_and_dtype_are_named(tmp_path, model):
    params = model[0]
    path = tmp_path / "ck.npz"
    changed = dict(params)
    changed["enc.b"] = np.zeros(5, np.float32)
    changed["head.W"] = params["head.W"].astype(np.float32)
    save_checkpoint(path, changed)
    with pytest.raises(ValueError) as info:
        load_checkpoint(path, expected_params=params)
    msg = str(info.value)
    assert "'param.enc.b': shape (5,) in the file, expected (4,)" in msg
    assert "'param.head.W': dtype float32 in the file, expected float64" in msg


def test_failing_save_keeps_previous_checkpoint_and_leaves_no_temp(tmp_path, model, monkeypatch):
    params = model[0]
    path = tmp_path / "ck.npz"
    save_checkpoint(path, params, meta={"step": 1})
    before = path.read_bytes()
    # (a) an object array is refused before anything is written
    with pytest.raises(TypeError, match="param 'bad' has dtype object"):
        save_checkpoint(path, {**params, "bad": np.array([{"a": 1}], dtype=object)})
    # (b) meta that JSON cannot encode
    with pytest.raises(TypeError, match="meta is not JSON-serialisable"):
        save_checkpoint(path, params, meta={"rng": np.random.default_rng(0)})
    # (c) an exception in the middle of writing the archive (disk full, kill, ...)
    def explode(f, **arrays):
        f.write(b"PK\x03\x04 half an archive")
        raise OSError("simulated failure mid-write")
    monkeypatch.setattr(np, "savez", explode)
    with pytest.raises(OSError, match="simulated failure"):
        save_checkpoint(path, params, meta={"step": 2})
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert _leftovers(tmp_path) == [] and sorted(os.listdir(tmp_path)) == ["ck.npz"]
    assert load_checkpoint(path, expected_params=params)[2] == {"step": 1}


def test_unknown_keys_are_rejected(tmp_path):
    path = tmp_path / "foreign.npz"
    np.savez(path, weights=np.zeros(3))
    with pytest.raises(ValueError, match="checkpoint_version"):
        load_checkpoint(path)
    np.savez(path, weights=np.zeros(3), checkpoint_version=np.array(1),
             meta=np.frombuffer(b"{}", np.uint8))
    with pytest.raises(ValueError, match=r"unknown keys \['weights'\]"):
        load_checkpoint(path)
