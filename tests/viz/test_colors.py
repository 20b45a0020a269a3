import numpy as np
import pytest

from rwref.data.classes import OCC3D_PALETTE
from rwref.viz.colors import (DEPTH_COLORMAP_ANCHORS, colorize_depth, colorize_semantics,
                              depth_colormap, overlay_sparse, overlay_sparse_depth,
                              overlay_sparse_semantics, palette_colors)


def test_palette_colors_are_the_occ3d_palette():
    ids = np.arange(18, dtype=np.uint8)
    assert np.array_equal(palette_colors(ids), OCC3D_PALETTE)
    assert palette_colors(np.array([4]))[0].tolist() == [0, 150, 245]      # car
    assert palette_colors(np.array([11]))[0].tolist() == [255, 0, 255]     # driveable surface
    assert palette_colors(np.array([17]))[0].tolist() == [255, 255, 255]   # free


def test_colorize_semantics_maps_every_pixel(rng):
    sem = rng.integers(0, 18, size=(5, 7)).astype(np.uint8)
    img = colorize_semantics(sem)
    assert img.shape == (5, 7, 3) and img.dtype == np.uint8
    for y in range(5):
        for x in range(7):
            assert img[y, x].tolist() == OCC3D_PALETTE[sem[y, x]].tolist()


def test_colorize_semantics_ignore_value():
    sem = np.array([[255, 4], [11, 255]], dtype=np.uint8)
    img = colorize_semantics(sem, ignore_value=255, ignore_color=(1, 2, 3))
    assert img[0, 0].tolist() == [1, 2, 3] and img[1, 1].tolist() == [1, 2, 3]
    assert img[0, 1].tolist() == [0, 150, 245] and img[1, 0].tolist() == [255, 0, 255]


def test_colorize_semantics_rejects_bad_input():
    with pytest.raises(ValueError, match="ids: class id 18"):
        colorize_semantics(np.array([[0, 18]], dtype=np.uint8))
    with pytest.raises(TypeError, match="integer"):
        colorize_semantics(np.zeros((2, 2), dtype=np.float32))
    with pytest.raises(ValueError, match=r"sem: expected a \(H, W\)"):
        colorize_semantics(np.zeros((2, 2, 1), dtype=np.uint8))
    with pytest.raises(ValueError, match="palette"):
        colorize_semantics(np.zeros((2, 2), dtype=np.uint8), palette=np.zeros((18, 3)))


def test_depth_colormap_hits_its_anchors_and_interpolates():
    knots = np.linspace(0, 1, 9)
    assert np.array_equal(depth_colormap(knots), DEPTH_COLORMAP_ANCHORS.astype(np.uint8))
    half = depth_colormap(np.array([1 / 16]))[0]      # midway between anchors 0 and 1
    assert half.tolist() == np.round((DEPTH_COLORMAP_ANCHORS[0] + DEPTH_COLORMAP_ANCHORS[1]) / 2).tolist()
    assert depth_colormap(np.array([-3.0, 7.0])).tolist() == [[68, 1, 84], [253, 231, 37]]


def test_colorize_depth_near_is_bright_far_is_dark_and_invalid_is_masked():
    d = np.array([[2.0, 6.0, 10.0], [0.0, np.nan, -1.0]])
    img = colorize_depth(d)
    assert img[0, 0].tolist() == [253, 231, 37]      # nearest -> the bright end
    assert img[0, 2].tolist() == [68, 1, 84]         # farthest -> the dark end
    assert img[0, 1].tolist() == [33, 145, 140]      # half way -> the middle anchor
    assert img[1].tolist() == [[0, 0, 0]] * 3        # no depth
    # A fixed scale: 6 m on [0, 12] is half way too; 14 m clips to the dark end.
    fixed = colorize_depth(np.array([[6.0, 14.0]]), d_min=0.0, d_max=12.0)
    assert fixed[0].tolist() == [[33, 145, 140], [68, 1, 84]]


def test_colorize_depth_rejects_bad_input():
    with pytest.raises(ValueError, match="depth"):
        colorize_depth(np.zeros(4))
    with pytest.raises(ValueError, match="d_min <= d_max"):
        colorize_depth(np.ones((2, 2)), d_min=5.0, d_max=1.0)


def test_overlay_sparse_paints_only_masked_pixels_and_blends():
    img = np.full((4, 5, 3), 100, dtype=np.uint8)
    colors = np.zeros((4, 5, 3), dtype=np.uint8)
    colors[1, 2] = (200, 0, 50)
    mask = np.zeros((4, 5), dtype=bool)
    mask[1, 2] = True
    out = overlay_sparse(img, colors, mask)
    assert out[1, 2].tolist() == [200, 0, 50]
    assert (np.delete(out.reshape(-1, 3), 1 * 5 + 2, axis=0) == 100).all()
    assert (img == 100).all()                        # the input is not modified
    half = overlay_sparse(img, colors, mask, alpha=0.5)
    assert half[1, 2].tolist() == [150, 50, 75]


def test_overlay_sparse_radius_grows_points_and_the_nearest_point_wins():
    img = np.zeros((1, 7, 3), dtype=np.uint8)
    colors = np.zeros((1, 7, 3), dtype=np.uint8)
    mask = np.zeros((1, 7), dtype=bool)
    colors[0, 0], colors[0, 3] = (10, 10, 10), (200, 200, 200)
    mask[0, 0] = mask[0, 3] = True
    out = overlay_sparse(img, colors, mask, radius=2)[0, :, 0].tolist()
    # x=1 is 1 px from A and 2 px from B -> A; x=2 is 2 px from A, 1 from B -> B;
    # x=4, 5 only reach B; x=6 is 3 px from B -> unpainted. A "last offset wins" or
    # "last point wins" implementation gets x=1 or x=2 wrong.
    assert out == [10, 10, 200, 200, 200, 200, 0]


def test_overlay_sparse_semantics_and_depth():
    img = np.zeros((2, 2, 3), dtype=np.uint8)
    sem = np.array([[255, 4], [255, 255]], dtype=np.uint8)
    out = overlay_sparse_semantics(img, sem)
    assert out[0, 1].tolist() == [0, 150, 245] and out[0, 0].tolist() == [0, 0, 0]
    depth = np.array([[0.0, 3.0], [0.0, 0.0]])
    out = overlay_sparse_depth(img, depth, d_min=3.0, d_max=9.0)
    assert out[0, 1].tolist() == [253, 231, 37] and (out[1] == 0).all()


def test_overlay_sparse_rejects_bad_input():
    img = np.zeros((2, 2, 3), dtype=np.uint8)
    ok = np.zeros((2, 2, 3), dtype=np.uint8)
    with pytest.raises(ValueError, match="mask"):
        overlay_sparse(img, ok, np.zeros((2, 2), dtype=np.uint8))
    with pytest.raises(ValueError, match="colors"):
        overlay_sparse(img, np.zeros((2, 3, 3), dtype=np.uint8), np.zeros((2, 2), bool))
    with pytest.raises(ValueError, match="image"):
        overlay_sparse(img.astype(np.float32), ok, np.zeros((2, 2), bool))
    with pytest.raises(ValueError, match="alpha"):
        overlay_sparse(img, ok, np.zeros((2, 2), bool), alpha=1.5)
