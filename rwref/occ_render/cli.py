"""``rwref render occ``: an occupancy grid rendered into a sample's six cameras.

    rwref render occ labels.npz --data DATASET --token TOKEN --out OUTDIR
    rwref render occ pred/gts/scene-0001/TOKEN/labels.npz --data DATASET --token TOKEN \\
        --out OUTDIR --mask none --backend numpy

Each voxel with a class (0..16) inside the mask becomes one hard Gaussian at its centre
(``voxel_gaussians``) and ``rwref.splat.render.render`` splats them into the sample's
cameras (``render_cameras``). Written to OUTDIR, per camera <CAM>:

    <CAM>_semantic.png   argmax class of Eq. 5, Occ3D palette (free = white)
    <CAM>_depth.png      D / alpha where alpha >= 0.5 (camera z, m), one colour scale for
                         all cameras (near = yellow, far = purple, no depth = black)
    <CAM>_alpha.png      1 - T_final as 8-bit grey
    <CAM>_overlay.png    the semantic colours blended over the camera image, by alpha / 2
    render.json          token, grid, labels file, mask, backend; per camera the
                         Gaussians in view and the depth range

OUTDIR is built in a hidden folder beside it and renamed into place when complete (an
earlier render there is replaced as a whole); it must not be, hold or lie inside the
data set, nor hold the labels file.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time

import numpy as np

__all__ = ["register", "run_render_occ", "render_occ", "MANIFEST", "OVERLAY_WEIGHT"]

MANIFEST = "render.json"
OVERLAY_WEIGHT = 0.5          # the label colour's share at alpha = 1; the photo stays visible
KINDS = ("semantic", "depth", "alpha", "overlay")


def register(subparsers) -> None:
    p = subparsers.add_parser("render", help="render occupancy grids into camera images")
    sp = p.add_subparsers(dest="render_command", metavar="WHAT")
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
    q = sp.add_parser("occ", help="render a labels.npz into a sample's six cameras (PNGs)",
                      description=__doc__.split("\n\n")[0])
    q.add_argument("labels", help="an Occ3D labels.npz, or any .npz whose 'semantics' is a "
                                  "preset grid (ground truth or prediction)")
    q.add_argument("--data", required=True, help="the data set folder (nuScenes tables)")
    q.add_argument("--token", required=True, help="the sample token whose cameras to use")
    q.add_argument("--out", required=True, help="output folder (replaced as a whole)")
    q.add_argument("--mask", choices=["camera", "lidar", "none"], default=None,
                   help="drop voxels outside this Occ3D mask (default: camera if the file "
                        "has mask_camera, else none)")
    q.add_argument("--backend", choices=["numba", "numpy"], default="numba",
                   help="splatting kernels (default numba; numpy is the slow reference)")
    q.set_defaults(func=run_render_occ)


def _error(msg: str) -> int:
    print(f"rwref render occ: error: {msg}", file=sys.stderr)
    return 2


def _checked_out(out_dir, labels, data) -> str:
    """The absolute OUTDIR, after refusing the places a render must not go."""
    from ..core.atomic import check_replaceable_dir, is_inside
    out = os.path.abspath(os.fspath(out_dir))
    if os.path.realpath(out) == os.path.realpath(labels):
        raise ValueError(f"--out {out_dir} is the input labels file; name a new folder")
    if is_inside(out, data) or is_inside(data, out):
        raise ValueError(f"--out {out_dir} is, holds or lies inside the data set ({data}); "
                         f"write the render to a folder of its own")
    if is_inside(labels, out):
        raise ValueError(f"--out {out_dir} holds the labels file {labels}; replacing the "
                         f"folder would delete it")
    check_replaceable_dir(out, out_dir, MANIFEST, "an earlier render")
    return out


def _mask(occ, name):
    """(mask name, mask array or None): --mask, defaulting like ``rwref view occ``."""
    if name is None:
        name = "camera" if occ.mask_camera is not None else "none"
    if name == "none":
        return name, None
    mask = occ.mask_camera if name == "camera" else occ.mask_lidar
    if mask is None:
        raise ValueError(f"{occ.path}: --mask {name} needs key 'mask_{name}', which the file "
                         f"does not have")
    return name, mask


def _write_png(path: str, rgb: np.ndarray) -> None:
    import cv2

    from ..core.atomic import atomic_path
    img = rgb[..., ::-1] if rgb.ndim == 3 else rgb          # OpenCV writes BGR
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise OSError(f"OpenCV could not encode {path}")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(buf.tobytes())


def _pictures(r, image: np.ndarray, depth_range) -> dict:
    """The four RGB (or grey) pictures of one camera's CameraRender."""
    from ..viz.colors import colorize_depth, colorize_semantics
    sem_rgb = colorize_semantics(r.semantic)
    w = (OVERLAY_WEIGHT * r.alpha)[..., None]
    overlay = np.round((1.0 - w) * image + w * sem_rgb).astype(np.uint8)
    return {"semantic": sem_rgb,
            "depth": colorize_depth(r.depth, *depth_range),
            "alpha": np.round(255.0 * np.clip(r.alpha, 0.0, 1.0)).astype(np.uint8),
            "overlay": overlay}


def render_occ(labels, data, token: str, out_dir, mask: str | None = None,
               backend: str = "numba", progress: bool = True) -> dict:
    """Render and write OUTDIR (see the module docstring); returns the render.json dict.
    Every refusal is a ValueError raised before anything is written."""
    from ..data.dataset import read_image
    from ..data.writers import finalize_dir
    from ..core.atomic import atomic_write_json
    from ..viz.occ_files import load_occupancy_file
    from .render_cameras import DEPTH_ALPHA_MIN, NEAR, render_cameras, sample_rig
    from .voxel_gaussians import HARD_OPACITY, SCALE_VOXELS, voxel_gaussians
    t0 = time.perf_counter()
    labels, data = os.path.abspath(os.fspath(labels)), os.path.abspath(os.fspath(data))
    if not os.path.isfile(labels):
        raise ValueError(f"labels file {labels}: no such file")
    if not os.path.isdir(data):
        raise ValueError(f"--data {data}: not a folder")
    final = _checked_out(out_dir, labels, data)
    occ = load_occupancy_file(labels)
    if occ.semantics.ndim != 3:
        raise ValueError(f"{labels}: 'semantics' has shape {occ.semantics.shape}; one (X, Y, Z) "
                         f"grid is needed, not a sequence")
    mask_name, mask_arr = _mask(occ, mask)
    rig = sample_rig(data, token)
    images = [read_image(p, hw) for p, hw in zip(rig.images, rig.hw)]   # before rendering
    g = voxel_gaussians(occ.semantics, occ.grid, mask_arr)
    renders = render_cameras(g, rig, backend, progress=progress)

    valid = [r.depth[r.depth > 0] for r in renders]
    every = np.concatenate(valid) if valid else np.zeros(0)
    depth_range = (float(every.min()), float(every.max())) if every.size else (None, None)
    cams = {}
    for name, r, d, hw, path in zip(rig.names, renders, valid, rig.hw, rig.images):
        cams[name] = {"image": os.path.relpath(path, data),
                      "hw": list(hw), "gaussians_in_view": r.in_view,
                      "covered_fraction": float(np.mean(r.alpha >= DEPTH_ALPHA_MIN)),
                      "depth_range_m": [float(d.min()), float(d.max())] if d.size else None}
    grid = occ.grid
    manifest = {"token": token, "labels": labels, "data": data, "mask": mask_name,
                "backend": backend,
                "grid": {"shape": list(grid.shape), "range_min": list(grid.range_min),
                         "range_max": list(grid.range_max), "voxel_size": grid.voxel_size},
                "gaussians": int(g.means.shape[0]),
                "gaussian": {"scale_voxels": list(SCALE_VOXELS), "opacity": HARD_OPACITY,
                             "rotation": [1.0, 0.0, 0.0, 0.0], "near_m": NEAR},
                "depth": f"D / alpha where alpha >= {DEPTH_ALPHA_MIN} (camera z, m), else 0",
                "depth_png_range_m": list(depth_range) if every.size else None,
                "cameras": cams}

    parent = os.path.dirname(final)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix="." + os.path.basename(final) + ".tmp-", dir=parent)
    os.chmod(tmp, 0o755)
    try:
        for name, r, image in zip(rig.names, renders, images):
            for kind, pic in _pictures(r, image, depth_range).items():
                _write_png(os.path.join(tmp, f"{name}_{kind}.png"), pic)
        manifest["seconds"] = round(time.perf_counter() - t0, 3)
        atomic_write_json(os.path.join(tmp, MANIFEST), manifest)
        finalize_dir(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return manifest


def run_render_occ(args) -> int:
    try:
        m = render_occ(args.labels, args.data, args.token, args.out, args.mask, args.backend)
    except (ValueError, TypeError) as e:
        return _error(str(e))
    except OSError as e:                   # an unreadable image, an unwritable OUTDIR
        where = f" ({e.filename})" if getattr(e, "filename", None) else ""
        return _error(f"{e.strerror or e}{where}")
    print(f"wrote {args.out}: {len(m['cameras'])} cameras x {len(KINDS)} PNGs, "
          f"{m['gaussians']} Gaussians, mask {m['mask']}, {m['seconds']:.1f} s")
    return 0
