"""voxel_gaussians: one hard Gaussian per occupied voxel, at its centre, with Img2Occ's scale."""

import numpy as np
import pytest

from rwref.config import OCC3D_GRID, GridConfig
from rwref.data.classes import FREE
from rwref.img2occ.anchors import SCALE_INIT
from rwref.occ_render.voxel_gaussians import (HARD_OPACITY, NUM_CHANNELS, background,
                                              voxel_gaussians)
from rwref.splat.composite import ALPHA_MAX

GRID = GridConfig((-4.0, -4.0, -0.8), (4.0, 4.0, 0.8), 0.4)     # 20 x 20 x 4


def _free():
    return np.full(GRID.shape, FREE, np.uint8)


def test_one_voxel_gets_its_centre_scale_identity_and_one_hot_class():
    sem = _free()
    sem[17, 10, 2] = 4                                            # car
    g = voxel_gaussians(sem, GRID)
    assert GRID.shape == (20, 20, 4)
    # centre = min + (i + 0.5) * 0.4 = (-4 + 7.0, -4 + 4.2, -0.8 + 1.0)
    np.testing.assert_allclose(g.means, [[3.0, 0.2, 0.2]], atol=1e-6)
    np.testing.assert_array_equal(g.quats, [[1.0, 0.0, 0.0, 0.0]])
    np.testing.assert_allclose(g.scales, [[0.4 * 0.35, 0.4 * 0.35, 0.4 * 0.2]], rtol=1e-6)
    np.testing.assert_allclose(g.scales[0], 0.4 * np.array(SCALE_INIT), rtol=1e-6)
    assert g.opacities.tolist() == [pytest.approx(0.999)] and HARD_OPACITY == ALPHA_MAX
    want = np.zeros((1, NUM_CHANNELS))
    want[0, 4] = 1.0
    np.testing.assert_array_equal(g.colors, want)
    assert g.classes.tolist() == [4] and g.index.tolist() == [[17, 10, 2]]


def test_free_and_masked_voxels_are_dropped_and_order_is_the_grid_order():
    sem = _free()
    sem[5, 1, 0], sem[2, 3, 1], sem[2, 3, 3], sem[9, 9, 2] = 11, 0, 16, 7
    mask = np.ones(GRID.shape, np.uint8)
    mask[9, 9, 2] = 0                                             # the pedestrian is masked
    g = voxel_gaussians(sem, GRID, mask)
    assert g.index.tolist() == [[2, 3, 1], [2, 3, 3], [5, 1, 0]]  # C order, x slowest
    assert g.classes.tolist() == [0, 16, 11]                      # class 0 ("others") is kept
    assert np.argmax(g.colors, axis=1).tolist() == [0, 16, 11]
    assert g.colors.sum(axis=1).tolist() == [1.0, 1.0, 1.0]
    assert np.all(g.colors[:, FREE] == 0)                         # free only from the background
    assert voxel_gaussians(sem, GRID).means.shape == (4, 3)       # no mask: all four
    assert voxel_gaussians(sem, GRID, mask.astype(bool)).means.shape == (3, 3)


def test_all_free_grid_gives_no_gaussians_with_the_right_shapes():
    g = voxel_gaussians(_free(), GRID)
    assert [a.shape for a in g] == [(0, 3), (0, 4), (0, 3), (0,), (0, NUM_CHANNELS), (0,), (0, 3)]


def test_background_is_the_one_hot_free_channel():
    bg = background()
    assert bg.shape == (18,) and bg[FREE] == 1.0 and bg.sum() == 1.0


def test_occ3d_grid_corner_voxels():
    sem = np.full(OCC3D_GRID.shape, FREE, np.uint8)
    sem[0, 0, 0], sem[199, 199, 15] = 1, 2
    g = voxel_gaussians(sem, OCC3D_GRID)
    np.testing.assert_allclose(g.means, [[-39.8, -39.8, -0.8], [39.8, 39.8, 5.2]], atol=1e-5)


@pytest.mark.parametrize("kwargs, sem, message", [
    ({}, np.full((20, 20, 5), FREE, np.uint8), r"semantics: expected shape \(X, Y, Z\) = \(20, 20, 4\)"),
    ({}, np.full((20, 20, 4), 18, np.uint8), r"\[0, 17\]"),
    ({}, np.full((20, 20, 4), 3.0), "integer class ids"),
    ({"mask": np.ones((20, 20, 3), bool)}, None, "mask: expected shape"),
    ({"mask": np.full((20, 20, 4), 2, np.uint8)}, None, "0/1"),
    ({"scale": (0.3, 0.0, 0.2)}, None, "scale"),
    ({"scale": (0.3, 0.2)}, None, "scale"),
    ({"opacity": 0.0}, None, "opacity"),
    ({"opacity": 1.5}, None, "opacity"),
])
def test_bad_inputs_name_the_problem(kwargs, sem, message):
    sem = _free() if sem is None else sem
    with pytest.raises((ValueError, TypeError), match=message):
        voxel_gaussians(sem, GRID, **kwargs)
