import pytest

from rwref.config import OCC3D_GRID, get_preset


def test_occ3d_geometry():
    assert OCC3D_GRID.shape == (200, 200, 16)
    assert OCC3D_GRID.num_voxels == 640_000


@pytest.mark.parametrize("name,shape,factor", [("smoke", (50, 50, 4), 4), ("tiny", (100, 100, 8), 2),
                                               ("paper", (200, 200, 16), 1)])
def test_presets(name, shape, factor):
    p = get_preset(name)
    assert p.grid.shape == shape and p.grid.factor_from_occ3d == factor
    lat = p.grid.shape[0] // p.vae.downsample
    assert lat * p.vae.downsample == p.grid.shape[0]


def test_unknown_preset():
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        get_preset("huge")
