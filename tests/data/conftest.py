"""Fixtures shared by the data-format tests: one hand-made data set written once."""

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))  # for `import _handmade`

from _handmade import make_recordings  # noqa: E402

from rwref.data.writers import write_dataset  # noqa: E402


@pytest.fixture(scope="session")
def handmade():
    """(recordings, split) of two 4-keyframe scenes (straight drive, left turn)."""
    recs = make_recordings(seed=0)
    return recs, {"train": [recs[0].name], "val": [recs[1].name]}


@pytest.fixture(scope="session")
def handmade_root(handmade, tmp_path_factory):
    """The hand-made recordings written with write_dataset (labels2d at 9x16). Read-only!"""
    recs, split = handmade
    root = tmp_path_factory.mktemp("handmade") / "ds"
    write_dataset(recs, root, split=split, labels2d_hw=[(9, 16)],
                  source={"kind": "handmade"})
    return str(root)
