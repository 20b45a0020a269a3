import numpy as np

from rwref.data.classes import OCC3D_PALETTE
from rwref.viz.bev import bev_image, bev_top_class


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
