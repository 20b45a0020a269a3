import numpy as np
import pytest

from rwref.amvae.bev import bev_image, bev_top_class
from rwref.amvae.toy import toy_scene
from rwref.data.classes import OCC3D_PALETTE


def test_bev_top_class_hand_case():
    occ = np.full((2, 2, 3), 17, np.uint8)
    occ[0, 0, 0] = 11                 # ground only
    occ[0, 1, :2] = (11, 4)           # car on the road: the car is seen from above
    occ[1, 0, 2] = 16                 # a floating crown
    assert bev_top_class(occ).tolist() == [[11, 4], [16, 17]]
    img = bev_image(occ)
    assert img.shape == (2, 2, 3)
    # map orientation: +x up, +y left -> voxel column (0, 0) is the bottom-right pixel
    assert np.array_equal(img[1, 1], OCC3D_PALETTE[11])
    assert np.array_equal(img[0, 0], OCC3D_PALETTE[17])


def test_toy_scene_looks_like_occupancy():
    occ = toy_scene(np.random.default_rng(0), (16, 16, 4))
    assert occ.dtype == np.uint8 and occ.shape == (16, 16, 4)
    assert (occ[..., 0] != 17).all()                    # a full ground layer
    assert (occ[..., 1:] == 17).mean() > 0.5            # mostly air above it
    assert {4, 11, 13, 15, 16} <= set(np.unique(occ).tolist())
    with pytest.raises(ValueError, match="too small"):
        toy_scene(np.random.default_rng(0), (4, 4, 1))
