"""Threshold calibration from 2D labels: first hits along camera rays."""

import numpy as np

from rwref.config import GridConfig
from rwref.img2occ.calibrate import first_hit_depths, threshold_scores

GRID = GridConfig((0.0, -2.0, 0.0), (10.0, 2.0, 2.0), 1.0)    # 10 x 4 x 2 voxels
# one camera at (-0.5, 0, 1) looking along +x (OpenCV: x right = -y, y down = -z)
C2E = np.array([[[0.0, 0, 1, -0.5], [-1, 0, 0, 0], [0, -1, 0, 1.0], [0, 0, 0, 1]]])
K = np.array([[[4.0, 0, 2], [0, 4, 2], [0, 0, 1]]])


def test_first_hit_and_scores():
    o = np.zeros(GRID.shape)
    o[6, :, :] = 0.3          # a faint wall at x in [6, 7)
    o[4, :, :] = 0.1          # fainter fog at x in [4, 5)
    seen = np.ones(GRID.shape, bool)
    pix = np.array([[0, 1, 1], [0, 2, 2]])      # two central pixels (rays nearly along +x)
    hits = first_hit_depths(o, seen, GRID, K, C2E, pix, taus=(0.05, 0.2, 0.5))
    # camera z of x = 4 (fog) is 4.5, of x = 6 (wall) 6.5; the half-voxel steps hit them
    # at the first sample past the face
    np.testing.assert_allclose(hits[0], 4.5, atol=0.5)
    np.testing.assert_allclose(hits[1], 6.5, atol=0.5)
    assert np.isinf(hits[2]).all()                         # nothing above 0.5
    depth = np.full((1, 4, 4), 6.6)
    mask = np.zeros((1, 4, 4), bool)
    mask[0, 1, 1] = mask[0, 2, 2] = True
    sc = threshold_scores(o, seen, GRID, K, C2E, depth, mask, taus=(0.05, 0.2, 0.5))
    np.testing.assert_allclose(sc, [0.0, 1.0, 0.0])
    # voxels no camera sees are ignored
    sc2 = threshold_scores(o, np.zeros(GRID.shape, bool), GRID, K, C2E, depth, mask,
                           taus=(0.05, 0.2))
    np.testing.assert_allclose(sc2, [0.0, 0.0])
