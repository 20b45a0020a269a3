"""rwref.core.atomic: whole files or none, strict JSON, no pickles."""

import json
import os

import numpy as np
import pytest

from rwref.core.atomic import atomic_path, atomic_savez, atomic_write_json


def test_json_is_strict_non_finite_values_become_null(tmp_path):
    path = tmp_path / "m.json"
    atomic_write_json(path, {"miou": float("nan"), "ious": [0.5, float("inf"), np.float64("nan")],
                             "nested": {"x": -float("inf"), "y": (1.0, 2)}, "n": 3})
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    # a strict parser (what JavaScript's JSON.parse does) accepts it
    def refuse(token):
        raise ValueError(token)
    back = json.loads(text, parse_constant=refuse)
    assert back == {"miou": None, "ious": [0.5, None, None], "nested": {"x": None, "y": [1.0, 2]},
                    "n": 3}


def test_a_failed_write_leaves_no_file_and_no_temporary(tmp_path):
    path = tmp_path / "out.npz"
    with pytest.raises(TypeError, match="pickles"):
        atomic_savez(path, ok=np.zeros(2), bad=np.array([{"a": 1}], dtype=object))
    assert os.listdir(tmp_path) == []
    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "half.txt") as tmp:
            open(tmp, "w").write("half")
            raise RuntimeError("crash mid-write")
    assert os.listdir(tmp_path) == []


def test_rename_replaces_the_old_file_only_when_complete(tmp_path):
    path = tmp_path / "m.json"
    atomic_write_json(path, {"v": 1})
    with pytest.raises(TypeError):                  # not serialisable: the old file stays
        atomic_write_json(path, {"v": object()})
    assert json.loads(path.read_text()) == {"v": 1}
    assert os.listdir(tmp_path) == ["m.json"]
