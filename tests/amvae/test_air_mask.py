import numpy as np
import pytest

from rwref.amvae.air_mask import merge_air, non_air_indicator, split_air


def test_split_eq11_12():
    o = np.array([[[0, 4, 17, 11]]], np.uint8)
    assert non_air_indicator(o).tolist() == [[[1, 1, 0, 1]]]
    o_air, o_nair = split_air(o)
    assert o_air.tolist() == [[[0, 0, 1, 0]]]
    assert o_nair.tolist() == [[[0, 4, 17, 11]]]


def test_merge_eq13_air_head_overrides():
    # two voxels; the air head says voxel 0 is air, voxel 1 is not
    air = np.zeros((1, 2, 2)); air[0, 1, 0] = 5.0; air[0, 0, 1] = 5.0
    nair = np.zeros((1, 18, 2)); nair[0, 4, 0] = 9.0; nair[0, 11, 1] = 9.0
    assert merge_air(air, nair).tolist() == [[17, 11]]


def test_bad_labels_and_shapes():
    with pytest.raises(ValueError, match="label 18"):
        split_air(np.array([18], np.uint8))
    with pytest.raises(TypeError, match="integer"):
        split_air(np.array([1.0]))
    with pytest.raises(ValueError, match="expected 2"):
        merge_air(np.zeros((1, 3, 2)), np.zeros((1, 18, 2)))
    with pytest.raises(ValueError, match="disagree"):
        merge_air(np.zeros((1, 2, 3)), np.zeros((1, 18, 2)))
