import numpy as np
import pytest

from rwref.amvae.toy import toy_scene


def test_toy_scene_looks_like_occupancy():
    occ = toy_scene(np.random.default_rng(0), (16, 16, 4))
    assert occ.dtype == np.uint8 and occ.shape == (16, 16, 4)
    assert (occ[..., 0] != 17).all()                    # a full ground layer
    assert (occ[..., 1:] == 17).mean() > 0.5            # mostly air above it
    assert {4, 11, 13, 15, 16} <= set(np.unique(occ).tolist())
    with pytest.raises(ValueError, match="too small"):
        toy_scene(np.random.default_rng(0), (4, 4, 1))
