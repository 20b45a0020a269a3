"""The reference-output framework: export -> check -> compare, and its failures."""

import io as _io
import json

import numpy as np
import pytest

from rwref.reference import io
from rwref.reference.registry import Case


def _make(rng):
    x = rng.standard_normal((3, 4))
    return {"input.x": x, "output.y": np.tanh(x), "grad.dx": 1 - np.tanh(x) ** 2}


@pytest.fixture
def fake_cases(monkeypatch):
    cases = {"toy": Case("toy", _make, eqs=(1,), seed=3)}
    monkeypatch.setattr(io, "all_cases", lambda: dict(cases))
    return cases


def test_export_check_roundtrip(tmp_path, fake_cases):
    folder = io.export(tmp_path, version=1)
    manifest = json.loads((folder / "manifest.json").read_text())
    entry = manifest["cases"]["toy"]
    assert entry["eqs"] == [1] and entry["seed"] == 3
    assert entry["arrays"]["input.x"]["shape"] == [3, 4]
    assert list(entry["arrays"]) == ["input.x", "output.y", "grad.dx"]  # pipeline order
    assert io.check(tmp_path, version=1, out=_io.StringIO())
    assert not list(tmp_path.glob(".v*"))  # no temporary folders left


def test_check_fails_when_the_code_changes(tmp_path, fake_cases, monkeypatch):
    io.export(tmp_path, version=1)

    def changed(rng):
        arrays = _make(rng)
        arrays["grad.dx"] = arrays["grad.dx"] * (1 + 1e-6)
        return arrays

    fake_cases["toy"] = Case("toy", changed, eqs=(1,), seed=3)
    out = _io.StringIO()
    assert not io.check(tmp_path, version=1, out=out)
    assert "FAIL toy" in out.getvalue() and "grad.dx" in out.getvalue()


def test_edited_file_is_detected(tmp_path, fake_cases):
    folder = io.export(tmp_path, version=1)
    arrays = io.load_case(folder / "toy.npz")
    arrays["output.y"][0, 0] += 1
    np.savez(folder / "toy.npz", **arrays)
    with pytest.raises(ValueError, match="sha256"):
        io.check(tmp_path, version=1, out=_io.StringIO())


def test_compare_reports_first_mismatch(tmp_path, fake_cases):
    folder = io.export(tmp_path, version=1)
    theirs = io.load_case(folder / "toy.npz")
    good = tmp_path / "toy.npz"
    np.savez(good, **theirs)
    assert io.compare(good, root=tmp_path, version=1, out=_io.StringIO())
    theirs["output.y"] = theirs["output.y"] + 1e-3   # diverges at the output
    theirs["grad.dx"] = theirs["grad.dx"] + 1e-3
    bad = tmp_path / "mine.npz"
    np.savez(bad, **theirs)
    out = _io.StringIO()
    assert not io.compare(bad, case="toy", root=tmp_path, version=1, out=out)
    assert "FIRST MISMATCH: output.y" in out.getvalue()
    # a float32 implementation passes with looser tolerances
    f32 = {k: v.astype(np.float32) for k, v in io.load_case(folder / "toy.npz").items()}
    np.savez(tmp_path / "f32.npz", **f32)
    assert not io.compare(tmp_path / "f32.npz", case="toy", root=tmp_path, version=1,
                          out=_io.StringIO())
    assert io.compare(tmp_path / "f32.npz", case="toy", root=tmp_path, version=1, rtol=1e-5,
                      atol=1e-6, out=_io.StringIO())


def test_compare_shape_and_missing_keys(tmp_path, fake_cases):
    folder = io.export(tmp_path, version=1)
    theirs = io.load_case(folder / "toy.npz")
    theirs["output.y"] = theirs["output.y"].T
    del theirs["grad.dx"]
    np.savez(tmp_path / "toy.npz", **theirs)
    out = _io.StringIO()
    assert not io.compare(tmp_path / "toy.npz", root=tmp_path, version=1, out=out)
    text = out.getvalue()
    assert "shape (4, 3) != expected (3, 4)" in text and "missing" in text


def test_bad_inputs(tmp_path, fake_cases):
    with pytest.raises(FileNotFoundError, match="reference export"):
        io.check(tmp_path, version=9, out=_io.StringIO())
    io.export(tmp_path, version=1)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable .npz"):
        io.compare(tmp_path / "junk.npz", case="toy", root=tmp_path, version=1)
    with pytest.raises(ValueError, match="no reference case 'nope'"):
        io.compare(tmp_path / "junk.npz", case="nope", root=tmp_path, version=1)


def test_case_keys_are_validated():
    bad = Case("bad", lambda rng: {"y": np.zeros(2)})
    with pytest.raises(ValueError, match="must start with"):
        bad.run()


def test_committed_reference_outputs_match_the_code():
    """`rwref reference check` on the committed tiny_data/reference: the golden test."""
    out = _io.StringIO()
    ok = io.check(out=out)
    assert ok, out.getvalue()
