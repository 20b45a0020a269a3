"""The committed checksums of the smoke set (seed 0) are reproduced by regeneration."""

import importlib.util
import os

import pytest

from rwref.cli import main
from rwref.data.checksums import compare_checksums, dataset_checksums, parse_checksums

CHECKSUMS = os.path.join(os.path.dirname(__file__), "..", "..", "tiny_data", "checksums",
                         "smoke_seed0.sha256")
HAVE_WORLD = importlib.util.find_spec("rwref.data.world.generate") is not None


@pytest.mark.slow
@pytest.mark.skipif(not HAVE_WORLD, reason="the synthetic world is not available")
@pytest.mark.skipif(not os.path.isfile(CHECKSUMS), reason="no committed smoke_seed0.sha256")
def test_smoke_seed0_regenerates_byte_identical(tmp_path):
    out = tmp_path / "smoke"
    assert main(["data", "synth", "--preset", "smoke", "--out", str(out), "--seed", "0"]) == 0
    with open(CHECKSUMS) as f:
        expected = parse_checksums(f.read(), CHECKSUMS)
    diffs = compare_checksums(expected, dataset_checksums(out))
    assert not diffs, ("regenerated smoke set differs from tiny_data/checksums/smoke_seed0.sha256 "
                       "(library versions? see tiny_data/README.md):\n" + "\n".join(diffs[:20]))


def test_committed_smoke_set_matches_its_checksums():
    """tiny_data/smoke (the embedded slice) is exactly the seed-0 smoke set."""
    root = os.path.join(os.path.dirname(CHECKSUMS), "..", "smoke")
    if not os.path.isdir(root):
        pytest.skip("tiny_data/smoke not present")
    with open(CHECKSUMS) as f:
        expected = parse_checksums(f.read(), CHECKSUMS)
    diffs = compare_checksums(expected, dataset_checksums(root))
    assert not diffs, "\n".join(diffs[:20])
