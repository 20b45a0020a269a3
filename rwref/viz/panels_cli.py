"""``rwref view panels``: ground truth and predictions of one sample as a PNG (no server).

    rwref view panels labels.npz --pred default=pred/labels.npz --pred paper=p/labels.npz \\
        --out views.png

One column per grid, a bird's-eye row and a side-view row (``panels.py``); voxels
outside the ground truth's ``mask_camera`` are drawn free (``--mask none`` keeps them).
"""

from __future__ import annotations

import os
import sys

from ..config import PRESETS

__all__ = ["register_panels"]


def _named_pred(text: str):
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise ValueError(f"--pred {text!r}: expected NAME=PATH (e.g. default=run/labels.npz)")
    return name, path


def _y_band(text: str | None):
    if text is None:
        return None
    lo, sep, hi = text.partition(":")
    try:
        return int(lo), int(hi)
    except ValueError:
        raise ValueError(f"--y-band {text!r}: expected LO:HI voxel indices, e.g. 45:55") from None


def register_panels(sp) -> None:
    q = sp.add_parser("panels", help="ground truth beside predictions: bird's-eye and side "
                                     "views in one PNG", description=__doc__.split("\n\n")[0])
    q.add_argument("path", help="the ground truth: an Occ3D labels.npz (or any semantics .npz)")
    q.add_argument("--pred", action="append", default=[], metavar="NAME=PATH",
                   help="a prediction of the same grid, titled NAME (repeatable)")
    q.add_argument("--out", required=True, metavar="OUT.png", help="the picture to write")
    q.add_argument("--mask", choices=["camera", "none"], default="camera",
                   help="draw voxels outside the ground truth's mask_camera as free (default)")
    q.add_argument("--y-band", metavar="LO:HI", default=None,
                   help="side view through the voxel rows LO..HI-1 of y (default: all)")
    q.add_argument("--scale", type=int, default=3, help="pixels per voxel (default 3)")
    q.add_argument("--json", metavar="OUT.json", default=None,
                   help="also write what the picture shows: its columns and their files, the "
                        "mask, the band, its size")
    q.add_argument("--preset", choices=sorted(PRESETS),
                   help="size preset of the grid (default: the preset whose grid shape matches)")
    q.set_defaults(func=run_view_panels)


def run_view_panels(args) -> int:
    from .occ_files import load_occupancy_file
    from .panels import occupancy_panels, write_png
    try:
        preds = [_named_pred(p) for p in args.pred]
        out = os.path.realpath(args.out)
        for path in [args.path] + [p for _, p in preds]:
            if os.path.realpath(path) == out:
                raise ValueError(f"--out {args.out} is an input; name another file")
        gt = load_occupancy_file(args.path, args.preset)
        if gt.semantics.ndim != 3:
            raise ValueError(f"{gt.path}: panels draw one frame; 'semantics' has shape "
                             f"{gt.semantics.shape}")
        mask = None
        if args.mask == "camera":
            if gt.mask_camera is None:
                raise ValueError(f"{gt.path}: --mask camera needs key 'mask_camera' (or pass "
                                 f"--mask none)")
            mask = gt.mask_camera
        grids = {"ground truth": gt.semantics}
        for name, path in preds:
            if name in grids:
                raise ValueError(f"--pred {name}=...: the name {name!r} is used twice")
            p = load_occupancy_file(path, args.preset)
            if p.semantics.shape != gt.semantics.shape:
                raise ValueError(f"{path}: prediction grid {p.semantics.shape} does not match "
                                 f"the ground truth {gt.semantics.shape} of {gt.path}")
            grids[name] = p.semantics
        band = _y_band(args.y_band)
        img = occupancy_panels(grids, mask=mask, y_band=band, scale=args.scale)
        write_png(args.out, img)
        if args.json:
            from ..core.atomic import atomic_write_json
            atomic_write_json(args.json, {
                "columns": list(grids), "files": [args.path] + [p for _, p in preds],
                "mask": args.mask, "y_band": list(band) if band else None,
                "scale": args.scale, "size_hw": list(img.shape[:2])})
    except (ValueError, TypeError) as e:
        print(f"rwref view panels: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"rwref view panels: error: could not write {args.out}: {e.strerror or e}",
              file=sys.stderr)
        return 2
    print(f"wrote {args.out} ({img.shape[1]}x{img.shape[0]} px)")
    return 0
