"""``rwref view occ``: look at occupancy grids in meshcat (live) or as a static page.

    rwref view occ labels.npz --html occ.html          # write a page, open it in any browser
    rwref view occ labels.npz --pred pred.npz           # live viewer on http://127.0.0.1:7000
    rwref view occ DATASET --token TOKEN --mask lidar --seconds 60
    rwref view occ labels.npz --pred pred.npz --diff --camera bev --html diff.html

The live viewer is meshcat's server bound to 127.0.0.1 (``server.py``); it stops when
``--seconds`` have passed or on Ctrl-C. With ``--pred`` the prediction is drawn to the
right of the ground truth, hidden by the ground truth's mask (the region Occ3D scores);
``--diff`` adds a third panel of true positives, false positives and false negatives
(``diff.py``). A ``semantics`` array of shape (T, X, Y, Z) plays as an animation.
Both pages show a class legend; ``page.html#hide=car`` hides a class, ``#camera=bev``
picks another start view (``legend.py``).
"""

from __future__ import annotations

import sys
import time

from ..cli_args import nonneg_float, port, positive_int
from ..config import PRESETS

from .cameras import CAMERA_PRESETS

__all__ = ["register", "run_view_occ"]


def register(subparsers) -> None:
    p = subparsers.add_parser("view", help="view occupancy grids in meshcat or as a static page")
    sp = p.add_subparsers(dest="view_command", metavar="WHAT")
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
    q = sp.add_parser("occ", help="view an Occ3D labels.npz (or any semantics .npz)",
                      description=__doc__.split("\n\n")[0])
    q.add_argument("path", help="a labels.npz / .npz with 'semantics', or a dataset folder "
                                "(then --token is needed)")
    q.add_argument("--token", help="sample token when PATH is a dataset folder")
    q.add_argument("--pred", help="a .npz whose 'semantics' is a prediction of the same grid")
    q.add_argument("--diff", action="store_true",
                   help="with --pred: add a panel of true positives, false positives and false "
                        "negatives inside the ground truth's mask")
    q.add_argument("--camera", choices=list(CAMERA_PRESETS), default="overview",
                   help="start view: overview (default), bev (straight down over the panels) "
                        "or chase (behind and above the ego, looking forward)")
    q.add_argument("--mask", choices=["camera", "lidar", "none"], default=None,
                   help="hide voxels outside this Occ3D mask (default: camera if present)")
    q.add_argument("--html", metavar="OUT.html", help="write a static page and exit")
    q.add_argument("--preset", choices=sorted(PRESETS),
                   help="size preset of the grid (default: the preset whose grid shape matches)")
    q.add_argument("--history", type=positive_int, default=None,
                   help="for a (T, X, Y, Z) sequence: number of observed frames")
    q.add_argument("--port", type=port, default=None, help="web port (default: 7000 or the next free)")
    q.add_argument("--seconds", type=nonneg_float, default=None,
                   help="keep the live viewer up this long (default: until Ctrl-C)")
    q.set_defaults(func=run_view_occ)
    from .panels_cli import register_panels
    register_panels(sp)


def _error(msg: str) -> int:
    print(f"rwref view occ: error: {msg}", file=sys.stderr)
    return 2


def _build_scene(args):
    import os

    from .occ_files import find_labels, load_occupancy_file
    from .scene import OccupancyScene

    if args.diff and not args.pred:
        raise ValueError("--diff compares a prediction with the ground truth: pass --pred PRED")
    path, cameras = args.path, None
    if os.path.isdir(path):
        if not args.token:
            raise ValueError(f"{path}: is a folder; pass --token TOKEN to pick a sample")
        path, cameras = find_labels(path, args.token)
    elif args.token:
        raise ValueError(f"--token is only used with a dataset folder, but {path} is not one")
    gt = load_occupancy_file(path, args.preset)

    mask_name = args.mask
    if mask_name is None:
        mask_name = "camera" if gt.mask_camera is not None else "none"
    mask = None
    if mask_name != "none":
        mask = gt.mask_camera if mask_name == "camera" else gt.mask_lidar
        if mask is None:
            raise ValueError(f"{gt.path}: --mask {mask_name} needs key 'mask_{mask_name}', "
                             f"which the file does not have")

    scene = OccupancyScene(gt.grid, history=args.history, camera=args.camera)
    scene.add_panel("ground truth", gt.semantics, masks=mask)
    if args.pred:
        pred = load_occupancy_file(args.pred, args.preset)
        if pred.grid != gt.grid or pred.semantics.shape[-3:] != gt.semantics.shape[-3:]:
            raise ValueError(f"{args.pred}: prediction grid {pred.semantics.shape} does not match "
                             f"the ground truth {gt.semantics.shape} of {gt.path}")
        pred_mask = mask
        if mask is not None and mask.ndim == 4 and pred.semantics.ndim == 3:
            pred_mask = mask[-1]
        scene.add_panel("prediction", pred.semantics, masks=pred_mask)
        if args.diff:
            if pred.semantics.shape != gt.semantics.shape:
                raise ValueError(f"--diff: {args.pred} has semantics {pred.semantics.shape} but "
                                 f"{gt.path} has {gt.semantics.shape}; the difference needs one "
                                 f"prediction frame per ground-truth frame")
            scene.add_difference("difference", gt.semantics, pred.semantics, masks=mask)
    if cameras is not None:
        scene.add_cameras(cameras.K, cameras.cam_to_ego, cameras.image_hw)
    return scene, gt.path


def _check_html_target(args) -> None:
    """--html must name a new page, never one of the inputs or a folder."""
    import os

    from ..core.atomic import is_inside
    out = os.path.realpath(args.html)
    for what, path in (("PATH", args.path), ("--pred", args.pred)):
        if path and os.path.realpath(path) == out:
            raise ValueError(f"--html {args.html} is the input {what}; writing the page would "
                             f"replace it: name another file")
    if os.path.isdir(out):
        raise ValueError(f"--html {args.html} is a folder; name a file such as page.html")
    if os.path.isdir(args.path) and is_inside(out, args.path):
        raise ValueError(f"--html {args.html} lies inside the data set {args.path}; "
                         f"write the page elsewhere")


def run_view_occ(args) -> int:
    try:
        if args.html:
            _check_html_target(args)
        scene, source = _build_scene(args)
        if args.html:
            from .html_export import export_html
            export_html(scene, args.html, title=f"rwref occupancy: {source}")
            print(f"wrote {args.html}")
            return 0
        cmds = scene.commands()
    except (ValueError, TypeError) as e:
        return _error(str(e))
    except OSError as e:                  # an unwritable --html place, a full disk
        return _error(f"could not write {args.html}: {e.strerror or e}")

    from .server import MeshcatServer
    try:
        server = MeshcatServer(port=args.port).start()
    except (RuntimeError, ValueError) as e:
        return _error(f"could not start the meshcat server: {e}")
    try:
        server.send_all(cmds)
        wait = "until Ctrl-C" if args.seconds is None else f"for {args.seconds:g} s"
        print(f"meshcat viewer (local only): {server.web_url}  (serving {wait})", flush=True)
        if args.seconds is None:
            while True:
                time.sleep(3600)
        else:
            time.sleep(max(0.0, args.seconds))
    except KeyboardInterrupt:
        print("stopping the viewer", file=sys.stderr)
    finally:
        server.stop()
    return 0
