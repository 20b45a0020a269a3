"""Surface layers: which fine layer of a coarse voxel holds a flat class (from 2D labels)."""

import numpy as np
import pytest

from rwref.config import GridConfig
from rwref.data.classes import FREE
from rwref.data.occ3d import downsample_majority
from rwref.img2occ.geometry import backproject_pixels, project_points
from rwref.img2occ.labels import upsample_to_occ3d
from rwref.img2occ.surface_layers import (NUM_CLASSES, apply_surface_layers,
                                          choose_surface_layers, layer_counts)

# the tiny grid's z axis: coarse 0.8 m voxels from -1 m, fine 0.4 m layers
GRID = GridConfig((-4.0, -4.0, -1.0), (4.0, 4.0, 5.4), 0.8)


def test_layer_counts_hand_case():
    # z = 0.0 -> fine layer floor(1.0 / 0.4) = 2 -> layer 0 of its coarse voxel;
    # z = 0.3 -> fine 3 -> layer 1;  z = 1.05 -> fine 5 -> layer 1;  z = -0.7 -> fine 0 -> 0
    pts = np.array([[0, 0, 0.0], [1, 1, 0.0], [0, 0, 0.3], [2, 0, 1.05], [0, 0, -0.7],
                    [9, 0, 0.0], [0, 0, 5.4]])          # the last two lie outside the grid
    cls = np.array([11, 11, 11, 4, 4, 11, 11])
    c = layer_counts(pts, cls, GRID, 2)
    assert c.shape == (NUM_CLASSES, 2)
    assert c[11].tolist() == [2, 1] and c[4].tolist() == [1, 1]
    assert c.sum() == 5


def test_choose_surface_layers_rule():
    counts = np.zeros((NUM_CLASSES, 2), np.int64)
    counts[11] = [950, 50]       # share 0.95 -> a surface in layer 0
    counts[13] = [10, 990]       # share 0.99 -> layer 1
    counts[4] = [600, 400]       # share 0.6 -> a volume (whole block)
    counts[12] = [50, 0]         # too few points to decide
    layers = choose_surface_layers(counts)
    assert layers[11] == 0 and layers[13] == 1
    assert layers[4] == -1 and layers[12] == -1 and layers[0] == -1
    assert choose_surface_layers(counts, min_share=0.96)[11] == -1
    # one fine layer per voxel (f = 1): nothing to choose
    assert (choose_surface_layers(counts[:, :1] * 0 + 500) == -1).all()


def test_apply_surface_layers_frees_the_other_layers():
    coarse = np.full((2, 2, 3), FREE, np.uint8)
    coarse[0, 0, 1] = 11          # road
    coarse[1, 0, 1] = 4           # a car: a volume
    coarse[0, 1, 2] = 13          # sidewalk, a surface in layer 1 (say)
    layers = -np.ones(NUM_CLASSES, np.int64)
    layers[11], layers[13] = 0, 1
    fine = apply_surface_layers(upsample_to_occ3d(coarse, 2), layers, 2)
    assert (fine[0:2, 0:2, 2] == 11).all() and (fine[0:2, 0:2, 3] == FREE).all()
    assert (fine[2:4, 0:2, 2:4] == 4).all()
    assert (fine[0:2, 2:4, 5] == 13).all() and (fine[0:2, 2:4, 4] == FREE).all()
    assert (fine == 11).sum() == 4 and (fine == 13).sum() == 4
    # the data's down-sampling (non-free majority, f = 2 needs one voxel) inverts it
    np.testing.assert_array_equal(downsample_majority(fine, 2), coarse)


def test_backproject_inverts_project(rng):
    K = np.array([[[100.0, 0, 88], [0, 100.0, 48], [0, 0, 1]]])
    c2e = np.eye(4)[None].copy()
    c2e[0, :3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]    # OpenCV camera looking along ego x
    c2e[0, :3, 3] = [1.0, 0.2, 1.5]
    rows, cols = rng.integers(0, 96, 20), rng.integers(0, 176, 20)
    depth = rng.uniform(2, 30, 20)
    pts = backproject_pixels(np.zeros(20, int), rows, cols, depth, K, c2e)
    uv, z = project_points(pts, c2e, K)
    np.testing.assert_allclose(z[0], depth, rtol=1e-12)
    np.testing.assert_allclose(uv[0], np.stack([cols + 0.5, rows + 0.5], 1), atol=1e-9)


def test_bad_input():
    with pytest.raises(ValueError, match="classes: expected labels 0..16"):
        layer_counts(np.zeros((1, 3)), np.array([17]), GRID, 2)
    with pytest.raises(ValueError, match="classes"):
        layer_counts(np.zeros((2, 3)), np.array([1]), GRID, 2)
    with pytest.raises(ValueError, match="min_share"):
        choose_surface_layers(np.zeros((NUM_CLASSES, 2), np.int64), min_share=0.4)
    with pytest.raises(ValueError, match="not a multiple of 2"):
        apply_surface_layers(np.zeros((2, 2, 3), np.uint8), -np.ones(NUM_CLASSES, int), 2)
    with pytest.raises(ValueError, match="layers"):
        apply_surface_layers(np.zeros((2, 2, 4), np.uint8), -np.ones(5, int), 2)
