"""Image colouring helpers for notebooks and the viewer (no matplotlib needed).

* ``palette_colors``      class ids (any shape) -> RGB uint8 (..., 3) from the Occ3D palette
* ``colorize_semantics``  a semantic map S (H, W) of class ids -> an RGB image (H, W, 3) uint8
* ``colorize_depth``      a depth map D (H, W) in metres -> an RGB image with a fixed colormap
* ``overlay_sparse``      paint sparse per-pixel colours (projected LiDAR labels) over an image

The semantic maps are the 2D labels of DESIGN.md §4 "Data and labels" (Eq. 5 renders the
same C-channel image; take its argmax before colouring). Depth is camera z (Eq. 4).
Nothing here is differentiable: these functions only make pictures.
"""

from __future__ import annotations

import numpy as np

from ..data.classes import OCC3D_PALETTE

__all__ = ["palette_colors", "colorize_semantics", "colorize_depth", "depth_colormap",
           "overlay_sparse", "overlay_sparse_semantics", "overlay_sparse_depth",
           "DEPTH_COLORMAP_ANCHORS"]

# Nine samples of matplotlib's "viridis" (t = 0, 1/8, ..., 1) as RGB 0..255. Linear
# interpolation between them is within 18/255 of the real colormap: plenty for a
# picture, and it keeps matplotlib out of the package.
DEPTH_COLORMAP_ANCHORS = np.array([
    [68, 1, 84], [71, 45, 123], [59, 82, 139], [44, 114, 142], [33, 145, 140],
    [40, 174, 128], [94, 201, 98], [173, 220, 48], [253, 231, 37],
], dtype=np.float64)


def _check_class_ids(name: str, ids: np.ndarray, num_classes: int) -> None:
    if not isinstance(ids, np.ndarray):
        raise TypeError(f"{name}: expected a numpy array, got {type(ids).__name__}")
    if ids.dtype.kind not in "iub":
        raise TypeError(f"{name}: expected an integer array of class ids, got dtype {ids.dtype}")
    if ids.size and (ids.min() < 0 or ids.max() >= num_classes):
        bad = np.argwhere((ids < 0) | (ids >= num_classes))[0]
        raise ValueError(f"{name}: class id {ids[tuple(bad)]} at index {tuple(int(i) for i in bad)} "
                         f"is outside [0, {num_classes - 1}]")


def _check_palette(palette) -> np.ndarray:
    palette = np.asarray(palette)
    if palette.ndim != 2 or palette.shape[1] != 3 or palette.dtype != np.uint8:
        raise ValueError(f"palette: expected a (C, 3) uint8 array, got {palette.shape} {palette.dtype}")
    return palette


def palette_colors(ids: np.ndarray, palette: np.ndarray = OCC3D_PALETTE) -> np.ndarray:
    """Look up the RGB colour of each class id: (...) int -> (..., 3) uint8.

    ``palette`` is (C, 3) uint8, by default the 18-entry Occ3D palette (17 = free, white).
    """
    palette = _check_palette(palette)
    _check_class_ids("ids", ids, palette.shape[0])
    return palette[ids.astype(np.intp)]


def colorize_semantics(sem: np.ndarray, palette: np.ndarray = OCC3D_PALETTE,
                       ignore_value: int | None = None,
                       ignore_color=(0, 0, 0)) -> np.ndarray:
    """Colour a semantic map S (H, W) of class ids -> RGB (H, W, 3) uint8.

    Pixels equal to ``ignore_value`` (e.g. 255 for "no LiDAR point here" in a sparse
    label map) get ``ignore_color``; every other value must be a valid class id.
    """
    if not isinstance(sem, np.ndarray) or sem.ndim != 2:
        raise ValueError(f"sem: expected a (H, W) array, got "
                         f"{getattr(sem, 'shape', type(sem).__name__)}")
    palette = _check_palette(palette)
    if ignore_value is None:
        return palette_colors(sem, palette)
    keep = sem != ignore_value
    out = np.empty(sem.shape + (3,), dtype=np.uint8)
    out[...] = np.asarray(ignore_color, dtype=np.uint8)
    if keep.any():
        out[keep] = palette_colors(sem[keep], palette)
    return out


def depth_colormap(t: np.ndarray) -> np.ndarray:
    """The fixed depth colormap: t in [0, 1] (any shape) -> RGB (..., 3) uint8.

    Piecewise-linear through ``DEPTH_COLORMAP_ANCHORS``; t is clipped to [0, 1].
    """
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
    knots = np.linspace(0.0, 1.0, len(DEPTH_COLORMAP_ANCHORS))
    rgb = np.stack([np.interp(t, knots, DEPTH_COLORMAP_ANCHORS[:, c]) for c in range(3)], axis=-1)
    return np.round(rgb).astype(np.uint8)


def colorize_depth(depth: np.ndarray, d_min: float | None = None, d_max: float | None = None,
                   invalid_color=(0, 0, 0)) -> np.ndarray:
    """Colour a depth map D (H, W) in metres -> RGB (H, W, 3) uint8.

    Near is bright (yellow), far is dark (purple): t = (d_max - d) / (d_max - d_min).
    Pixels with d <= 0 or a non-finite d are "no depth" (sparse LiDAR maps) and get
    ``invalid_color``. ``d_min``/``d_max`` default to the valid pixels' min and max;
    pass fixed values to compare several images on one scale.
    """
    if not isinstance(depth, np.ndarray) or depth.ndim != 2:
        raise ValueError(f"depth: expected a (H, W) array, got "
                         f"{getattr(depth, 'shape', type(depth).__name__)}")
    if depth.dtype.kind not in "fiu":
        raise TypeError(f"depth: expected a numeric array, got dtype {depth.dtype}")
    d = depth.astype(np.float64)
    valid = np.isfinite(d) & (d > 0)
    out = np.empty(d.shape + (3,), dtype=np.uint8)
    out[...] = np.asarray(invalid_color, dtype=np.uint8)
    if not valid.any():
        return out
    lo = float(d[valid].min()) if d_min is None else float(d_min)
    hi = float(d[valid].max()) if d_max is None else float(d_max)
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi < lo:
        raise ValueError(f"colorize_depth: need finite d_min <= d_max, got {lo}, {hi}")
    span = hi - lo if hi > lo else 1.0   # a constant map: every valid pixel gets t = 1
    out[valid] = depth_colormap((hi - d[valid]) / span)
    return out


def _disk_offsets(radius: int):
    """(dy, dx) offsets within ``radius`` (Chebyshev), nearest first (centre first)."""
    offs = [(dy, dx) for dy in range(-radius, radius + 1) for dx in range(-radius, radius + 1)]
    # Sort by squared distance, then by the offset itself so that ties are deterministic.
    return sorted(offs, key=lambda o: (o[0] * o[0] + o[1] * o[1], o))


def overlay_sparse(image: np.ndarray, colors: np.ndarray, mask: np.ndarray,
                   alpha: float = 1.0, radius: int = 0) -> np.ndarray:
    """Paint sparse colours over an image (a copy is returned).

    image  (H, W, 3) uint8, the camera picture
    colors (H, W, 3) uint8, a colour for every pixel where ``mask`` is True
    mask   (H, W) bool, which pixels carry a label (a projected LiDAR point)
    alpha  blend weight of the label colour, in [0, 1]
    radius grow each labelled pixel into a (2r+1)^2 square so single points are visible;
           where squares overlap, the labelled pixel nearest to the target pixel wins.
    """
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 \
            or image.dtype != np.uint8:
        raise ValueError(f"image: expected a (H, W, 3) uint8 array, got "
                         f"{getattr(image, 'shape', None)} {getattr(image, 'dtype', None)}")
    h, w = image.shape[:2]
    if colors.shape != (h, w, 3) or colors.dtype != np.uint8:
        raise ValueError(f"colors: expected a ({h}, {w}, 3) uint8 array, got "
                         f"{colors.shape} {colors.dtype}")
    if mask.shape != (h, w) or mask.dtype != np.bool_:
        raise ValueError(f"mask: expected a ({h}, {w}) bool array, got {mask.shape} {mask.dtype}")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha: expected a value in [0, 1], got {alpha}")
    if int(radius) != radius or radius < 0:
        raise ValueError(f"radius: expected a non-negative integer, got {radius}")

    painted = np.zeros((h, w), dtype=bool)      # target pixels already given a colour
    paint = np.zeros((h, w, 3), dtype=np.uint8)
    for dy, dx in _disk_offsets(int(radius)):
        # Shift the mask and colours by (dy, dx): source pixel (y, x) lands on (y+dy, x+dx).
        ys, yd = slice(max(0, -dy), h - max(0, dy)), slice(max(0, dy), h - max(0, -dy))
        xs, xd = slice(max(0, -dx), w - max(0, dx)), slice(max(0, dx), w - max(0, -dx))
        new = mask[ys, xs] & ~painted[yd, xd]    # nearer sources were painted first
        paint[yd, xd][new] = colors[ys, xs][new]
        painted[yd, xd] |= new
    out = image.copy()
    blended = (1.0 - alpha) * image[painted].astype(np.float64) + alpha * paint[painted]
    out[painted] = np.round(blended).astype(np.uint8)
    return out


def overlay_sparse_semantics(image: np.ndarray, sem: np.ndarray, ignore_value: int = 255,
                             alpha: float = 1.0, radius: int = 0,
                             palette: np.ndarray = OCC3D_PALETTE) -> np.ndarray:
    """Overlay a sparse semantic map (H, W) (``ignore_value`` = no label) on an image."""
    mask = sem != ignore_value
    colors = colorize_semantics(sem, palette, ignore_value=ignore_value)
    return overlay_sparse(image, colors, mask, alpha=alpha, radius=radius)


def overlay_sparse_depth(image: np.ndarray, depth: np.ndarray, d_min: float | None = None,
                         d_max: float | None = None, alpha: float = 1.0,
                         radius: int = 0) -> np.ndarray:
    """Overlay a sparse depth map (H, W) (d <= 0 = no point) on an image."""
    mask = np.isfinite(depth) & (depth > 0)
    colors = colorize_depth(depth, d_min, d_max)
    return overlay_sparse(image, colors, mask, alpha=alpha, radius=radius)

