import numpy as np
import pytest

from rwref.data.classes import OCC3D_PALETTE
from rwref.viz.section import side_class, side_image


def test_side_class_hand_case():
    occ = np.full((2, 3, 2), 17, np.uint8)
    occ[0, 2, 0] = 11                 # road at the far side of the band
    occ[0, 1, 0] = 4                  # a car nearer the viewer hides it
    occ[1, 0, 1] = 16                 # a crown at the viewer's side, high up
    assert side_class(occ).tolist() == [[4, 17], [17, 16]]
    # the band y in [2, 3) skips the car and the crown: a section through the road
    assert side_class(occ, (2, 3)).tolist() == [[11, 17], [17, 17]]
    img = side_image(occ)
    assert img.shape == (2, 2, 3)     # (Z, X, 3): z up, +x to the right
    assert np.array_equal(img[1, 0], OCC3D_PALETTE[4])    # x = 0, z = 0: bottom-left
    assert np.array_equal(img[0, 1], OCC3D_PALETTE[16])   # x = 1, z = 1: top-right


def test_side_class_bad_input():
    occ = np.full((2, 3, 2), 17, np.uint8)
    with pytest.raises(ValueError, match="y_band"):
        side_class(occ, (2, 2))
    with pytest.raises(ValueError, match="y_band"):
        side_class(occ, (0, 4))
    with pytest.raises(ValueError, match="y_band"):
        side_class(occ, "wide")
    with pytest.raises(ValueError, match="occ"):
        side_class(np.full((2, 3), 17, np.uint8))
    with pytest.raises(ValueError, match="occ"):
        side_class(np.full((2, 3, 2), 18, np.uint8))
