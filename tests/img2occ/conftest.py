"""Fixtures of the Img2Occ tests: a toy scene (float64) and a small smoke-preset data set."""

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))  # for `import _margins`

from rwref.config import DataConfig, get_preset  # noqa: E402
from rwref.img2occ.toy import toy_model as _toy_model  # noqa: E402

# The seed of the end-to-end gradcheck: its scene and parameters keep every
# Gaussian-pixel pair of the labelled pixels >= 1e-3 (relative) from the
# rasterizer's thresholds (test_model.py asserts this before checking).
GRADCHECK_SEED = 1


def toy_model(seed: int = GRADCHECK_SEED, spec=None):
    """(spec, model, inputs, targets) in float64 with every parameter non-trivial."""
    return _toy_model(seed, spec)[:4]


@pytest.fixture
def toy():
    return toy_model()


SMOKE_TEST_DATA = DataConfig(num_scenes=2, keyframes_per_scene=3, val_scenes=1, test_scenes=0,
                             lidar_beams=16, lidar_azimuth_steps=256)


@pytest.fixture(scope="session")
def smoke_data(tmp_path_factory):
    """A smoke-preset data set: 2 scenes x 3 keyframes (one train, one val). Read-only!"""
    from rwref.data.cli import synth_split
    from rwref.data.synth.generate import generate_scene
    from rwref.data.writers import write_dataset
    preset = get_preset("smoke", data=SMOKE_TEST_DATA)
    root = tmp_path_factory.mktemp("img2occ_data") / "smoke"
    recs = [generate_scene(preset, 0, k) for k in range(2)]
    write_dataset(recs, root, split=lambda names: synth_split(names, 1),
                  labels2d_hw=[preset.images.hw], source={"kind": "synthetic-test"})
    return str(root)


@pytest.fixture(scope="session")
def smoke_run(smoke_data, tmp_path_factory):
    """A short smoke-preset training run (its folder and metrics). Read-only!"""
    from rwref.img2occ.train import TrainOptions, train_img2occ
    out = tmp_path_factory.mktemp("img2occ_run") / "run"
    m = train_img2occ(smoke_data, "smoke", out, TrainOptions(steps=12, val_every=12, val_samples=2,
                                                               lr=5e-3, warmup=2),
                      progress=False)
    return str(out), m
