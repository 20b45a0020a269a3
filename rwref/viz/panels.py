"""Ground truth beside predictions as one picture: a bird's-eye row and a side-view row.

    img = occupancy_panels({"ground truth": gt, "default": pred}, mask=mask_camera)
    write_png("views.png", img)

Each named grid (X, Y, Z) becomes one column: on top its bird's-eye view (``bev.py``,
+x up), below it a side view through a band of the grid (``section.py``, z up, +x to
the right). With ``mask`` (the ground truth's ``mask_camera``, the region Occ3D scores)
every voxel outside it is drawn as free in every grid, so the picture shows what the
metric sees. Panels are scaled up by whole pixels (nearest), the side view's height by
``height_exaggeration`` more, and titled with OpenCV's Hershey font; a last row lists
the colours of the classes that occur. Not differentiable; the output is RGB uint8.
"""

from __future__ import annotations

import numpy as np

from ..core.atomic import atomic_path
from ..data.classes import FREE, OCC3D_CLASSES, OCC3D_PALETTE
from ..eval.occupancy_metrics import check_occupancy

from .bev import bev_image
from .section import side_image

__all__ = ["occupancy_panels", "write_png", "GAP", "TITLE_H"]

GAP = 6             # px between panels (and before the first)
TITLE_H = 22        # px of the title strip above each column: panels start at (TITLE_H, GAP)
_BG = 255           # white background


def _text(img: np.ndarray, text: str, x: int, y: int, scale: float = 0.45) -> None:
    import cv2   # OpenCV draws the text (a dependency already: image IO of rwref.data)
    cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)


def _scaled(img: np.ndarray, sy: int, sx: int) -> np.ndarray:
    return np.repeat(np.repeat(img, sy, axis=0), sx, axis=1)


def _frame(img: np.ndarray, y: int, x: int, h: int, w: int) -> None:
    """A grey 1-px line just outside the panel at (y, x) of size (h, w): free is white too."""
    img[y - 1, x - 1:x + w + 1] = img[y + h, x - 1:x + w + 1] = 160
    img[y - 1:y + h + 1, x - 1] = img[y - 1:y + h + 1, x + w] = 160


def _legend(classes, width: int) -> np.ndarray:
    """Swatches and names of ``classes``, wrapped into rows of ``width`` px."""
    item_w, row_h = 150, 20
    per_row = max(1, width // item_w)
    rows = max(1, -(-len(classes) // per_row))
    out = np.full((rows * row_h + 4, width, 3), _BG, np.uint8)
    for k, c in enumerate(classes):
        r, col = divmod(k, per_row)
        x, y = col * item_w + 4, r * row_h + 4
        out[y:y + 12, x:x + 12] = OCC3D_PALETTE[c]
        out[y:y + 12, x] = out[y:y + 12, x + 11] = 0          # a frame so white shows
        out[y, x:x + 12] = out[y + 11, x:x + 12] = 0
        _text(out, OCC3D_CLASSES[c], x + 16, y + 11, 0.4)
    return out


def occupancy_panels(grids: dict, mask: np.ndarray | None = None, y_band=None,
                     scale: int = 3, height_exaggeration: int = 2) -> np.ndarray:
    """{title: occ (X, Y, Z) class ids} (same shape, in order) -> RGB uint8 picture."""
    if not grids:
        raise ValueError("occupancy_panels: no grid to draw")
    if scale < 1 or height_exaggeration < 1:
        raise ValueError(f"scale and height_exaggeration must be >= 1, got {scale}, "
                         f"{height_exaggeration}")
    shape = None
    shown = {}
    for title, occ in grids.items():
        check_occupancy(f"grids[{title!r}]", occ)
        if occ.ndim != 3 or (shape is not None and occ.shape != shape):
            raise ValueError(f"grids[{title!r}]: expected (X, Y, Z) like the first grid "
                             f"{shape}, got shape {occ.shape}")
        shape = occ.shape
        shown[title] = occ
    if mask is not None:
        mask = np.asarray(mask)
        # Occ3D stores its masks as uint8 0/1: take those, refuse anything else
        if mask.shape != shape or not (mask.dtype == bool or (
                mask.dtype.kind in "iu" and np.isin(mask, (0, 1)).all())):
            raise ValueError(f"mask: expected a bool (or 0/1 integer) array of shape {shape}, "
                             f"got {mask.dtype} {mask.shape}")
        mask = mask.astype(bool)
        shown = {t: np.where(mask, occ, FREE).astype(np.uint8) for t, occ in shown.items()}
    bevs = [_scaled(bev_image(o), scale, scale) for o in shown.values()]
    sides = [_scaled(side_image(o, y_band), scale * height_exaggeration, scale)
             for o in shown.values()]
    col_w = max(b.shape[1] for b in bevs)
    height = TITLE_H + bevs[0].shape[0] + GAP + sides[0].shape[0] + GAP
    width = len(bevs) * col_w + (len(bevs) + 1) * GAP
    out = np.full((height, width, 3), _BG, np.uint8)
    for k, (title, bev, side) in enumerate(zip(shown, bevs, sides)):
        x = GAP + k * (col_w + GAP)
        _text(out, str(title), x, TITLE_H - 7)
        y = TITLE_H
        out[y:y + bev.shape[0], x:x + bev.shape[1]] = bev
        _frame(out, y, x, *bev.shape[:2])
        y += bev.shape[0] + GAP
        out[y:y + side.shape[0], x:x + side.shape[1]] = side
        _frame(out, y, x, *side.shape[:2])
    present = sorted(set(np.unique(np.concatenate([o.ravel() for o in shown.values()])).tolist())
                     - {FREE})
    return np.concatenate([out, _legend(present, width)], axis=0)


def write_png(path, img: np.ndarray) -> None:
    """Write an RGB uint8 (H, W, 3) picture as PNG, atomically (temp file, then rename)."""
    import cv2
    if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 \
            or img.shape[2] != 3:
        raise ValueError(f"write_png: expected an RGB uint8 (H, W, 3) array, got "
                         f"{getattr(img, 'dtype', type(img).__name__)} "
                         f"{getattr(img, 'shape', '')}")
    ok, data = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]))   # OpenCV is BGR
    if not ok:
        raise ValueError(f"write_png: OpenCV could not encode {path}")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data.tobytes())
