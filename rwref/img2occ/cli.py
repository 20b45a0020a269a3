"""``rwref train img2occ``, ``rwref labels generate`` and ``rwref eval occ``.

    rwref train img2occ --data DIR --preset smoke|tiny|paper --out RUN_DIR [--steps N] [--seed S]
        [--lr LR] [--val-every K] [--val-samples M] [--class-weights none|inv_sqrt]
        [--multi-frame K] [--neighbour-weight W]   (Eq. 6-7 on keyframes t-K..t+K too)
        [--neighbour-metric-depth-weight W]   (L_md on those cameras too)
        [--stereo]   (the temporal stereo depth head: the previous keyframe's features too)
    rwref labels generate --checkpoint RUN_DIR/checkpoint.npz --data DIR --out DIR
        [--split all|train|val] [--threshold P] [--full-blocks]
    rwref eval occ --pred DIR --data DIR [--split val] [--grid occ3d|preset --preset P]
        [--out-md FILE]
    rwref eval occ-sources --checkpoint RUN_DIR/checkpoint.npz --data DIR [--split val]
        [--out FILE.json]     (carving study: rendered or LiDAR depth x classes, studies/carve.py)
    rwref eval label-ceiling --checkpoint RUN_DIR/checkpoint.npz --data DIR [--split val]
        [--frames 0,2,5] [--out FILE.json]   (perfect carvings of 1 or 2k+1 frames' 2D
        labels on the run's grid and at 0.4 m, studies/label_ceiling.py)
    rwref eval learning-curve --data DIR --preset P --out DIR --points 300,1000,3000
        [--steps N] [the options of train img2occ] [--split val]   (label-rule mIoU of one
        run at each point, studies/learning_curve.py)

Training resumes from RUN_DIR/checkpoint.npz when it exists and continues
exactly where it stopped (same losses as an uninterrupted run). Bad input (a
missing folder, images of the wrong size or number, missing 2D labels, a
checkpoint of another model) ends with a one-line error and exit code 2.
"""

from __future__ import annotations

import os
import sys

import numpy as np

from ..cli_args import (add_training_arguments, nonneg_float, nonneg_int, positive_int,
                        unit_float)
from ..data.splits import SPLIT_CHOICES
from ..config import PRESETS

__all__ = ["register"]


def add_img2occ_training_arguments(t, out_help: str) -> None:
    """The options of ``rwref train img2occ`` (also those of ``rwref eval learning-curve``,
    which trains the same way)."""
    add_training_arguments(t, data_help="data set folder (rwref data synth/convert)",
                           out_help=out_help)
    t.add_argument("--val-every", type=positive_int, default=50, help="validate every K steps")
    t.add_argument("--val-samples", type=nonneg_int, default=8, help="val samples per validation")
    t.add_argument("--class-weights", default=None, choices=("none", "inv_sqrt"),
                   help="class weights of L_sem (default inv_sqrt; none with --paper-loss)")
    t.add_argument("--depth-weight", type=nonneg_float, default=1.0, help="weight of L_dep in Eq. 7")
    t.add_argument("--paper-loss", action="store_true",
                   help="Eq. 7 alone: no auxiliary terms, no class weights, no 2D warm-up of "
                        "the encoder (an option given beside it adds that one back)")
    t.add_argument("--depth-net-weight", type=nonneg_float, default=None,
                   help="weight of the auxiliary depth-distribution loss L_dn")
    t.add_argument("--sem2d-weight", type=nonneg_float, default=None,
                   help="weight of the auxiliary 2D semantic loss L_s2d")
    t.add_argument("--threshold", type=unit_float, default=None,
                   help="occupancy threshold on the opacity (default: calibrated from 2D labels)")
    t.add_argument("--metric-depth-weight", type=nonneg_float, default=None,
                   help="weight of the optional metric depth loss L_md")
    t.add_argument("--termination-weight", type=nonneg_float, default=None,
                   help="weight of the optional ray-termination loss L_term")
    t.add_argument("--free-space-weight", type=nonneg_float, default=None,
                   help="weight of the free-space prior L_fs (mean opacity of the seen voxels)")
    t.add_argument("--encoder-steps", type=nonneg_int, default=None,
                   help="2D warm-up steps of the image encoder before the end-to-end training "
                        "(default: the preset's; 0 = none)")
    t.add_argument("--multi-frame", type=nonneg_int, default=None, metavar="K",
                   help="also render the Gaussians into the cameras of the keyframes t-K..t+K "
                        "of the scene and supervise them with those frames' 2D labels, moving "
                        "objects masked (Eq. 6-7; default: the preset's, 2 at tiny, 0 at smoke; "
                        "0: the current frame only)")
    t.add_argument("--neighbour-weight", type=nonneg_float, default=1.0, metavar="W",
                   help="weight of the neighbour keyframes' Eq. 6-7 term (with --multi-frame)")
    t.add_argument("--neighbour-metric-depth-weight", type=nonneg_float, default=0.0,
                   metavar="W", help="weight of L_md on the neighbour keyframes' cameras "
                   "(inside their term, with --multi-frame; 0 = off)")
    t.add_argument("--stereo", action="store_true",
                   help="temporal stereo depth: the depth head also sees the matching cost "
                        "against the previous keyframe's features (stereo_head.py; a resumed "
                        "run keeps its checkpoint's setting)")
    t.add_argument("--checkpoint-every", type=positive_int, default=25)
    t.add_argument("--no-progress", action="store_true")


def register(subparsers, groups) -> None:
    t = groups["train"].add_parser("img2occ", help="train Img2Occ from 2D labels (Gaussian splatting)")
    add_img2occ_training_arguments(t, "run folder: checkpoint.npz, metrics.json, ...")
    t.set_defaults(func=cmd_train)

    lab = subparsers.add_parser("labels", help="3D occupancy labels from a trained Img2Occ")
    lsp = lab.add_subparsers(dest="labels_command", metavar="SUBCOMMAND")
    g = lsp.add_parser("generate", help="write Occ3D-format labels.npz for every sample")
    g.add_argument("--checkpoint", required=True)
    g.add_argument("--data", required=True)
    g.add_argument("--out", required=True)
    g.add_argument("--split", default="all", choices=SPLIT_CHOICES)
    g.add_argument("--threshold", type=unit_float, default=None,
                   help="occupancy threshold (default: the run's calibration.json, else 0.5)")
    g.add_argument("--full-blocks", action="store_true",
                   help="copy every coarse voxel into its whole 0.4 m block, also the flat "
                        "classes (default: the run's surface layers)")
    g.add_argument("--no-progress", action="store_true")
    g.set_defaults(func=cmd_labels)
    lab.set_defaults(func=lambda args: (lab.print_help(), 0)[1])

    e = groups["eval"].add_parser("occ", help="Occ3D mIoU of predicted labels (Table 1 layout)")
    e.add_argument("--pred", required=True, help="folder with gts/<scene>/<token>/labels.npz")
    e.add_argument("--data", required=True)
    e.add_argument("--split", default="val", choices=SPLIT_CHOICES)
    e.add_argument("--grid", default="occ3d", choices=("occ3d", "preset"),
                   help="compare at 0.4 m (occ3d) or down-sampled to --preset's grid")
    e.add_argument("--preset", default=None, choices=sorted(PRESETS))
    e.add_argument("--method", default="rwref Img2Occ", help="the table row's name")
    e.add_argument("--out-md", default=None,
                   help="also write the table to this file (and the numbers to a .json beside it)")
    e.set_defaults(func=cmd_eval)

    c = groups["eval"].add_parser(
        "occ-sources", help="split Img2Occ's 3D error into depth and classes (carving study)")
    c.add_argument("--checkpoint", required=True, help="RUN_DIR/checkpoint.npz of Img2Occ")
    c.add_argument("--data", required=True)
    c.add_argument("--split", default="val", choices=SPLIT_CHOICES)
    c.add_argument("--out", default=None, help="also write the numbers to this .json")
    c.add_argument("--no-progress", action="store_true")
    c.set_defaults(func=cmd_eval_sources)

    lc = groups["eval"].add_parser(
        "label-ceiling", help="what perfectly carved 2D labels of 1 or 2k+1 frames would score")
    lc.add_argument("--checkpoint", required=True,
                    help="RUN_DIR/checkpoint.npz of Img2Occ (its grid and surface layers)")
    lc.add_argument("--data", required=True)
    lc.add_argument("--split", default="val", choices=SPLIT_CHOICES)
    lc.add_argument("--frames", default="0,2,5",
                    help="comma-separated k: carve frames t-k..t+k (static classes from t +- k)")
    lc.add_argument("--out", default=None, help="also write the numbers to this .json")
    lc.add_argument("--no-progress", action="store_true")
    lc.set_defaults(func=cmd_eval_ceiling)

    cv = groups["eval"].add_parser(
        "learning-curve", help="label-rule mIoU of one Img2Occ run at several step counts")
    add_img2occ_training_arguments(cv, "study folder: run/, step_N/, labels_N/, curve.json")
    cv.add_argument("--points", required=True,
                    help="comma-separated end-to-end steps to score, increasing; the run "
                         "stops at the last (--steps, the schedule's length, defaults to it)")
    cv.add_argument("--split", default="val", choices=SPLIT_CHOICES,
                    help="the split whose labels are scored")
    cv.set_defaults(func=cmd_eval_curve)


def _ious_json(ious) -> list:
    """Absent classes have IoU NaN; JSON has no NaN, so they are written as null."""
    return [None if not np.isfinite(x) else float(x) for x in ious]


def _print_rows(rows: dict, what: str) -> None:
    """A Table 1 style table of {name: {"miou", "ious"}} rows (the diagnostics' output)."""
    from ..eval.tables import occupancy_table
    print(f"Occ3D mIoU over classes 0-16 inside mask_camera, {what}")
    print(occupancy_table([{"method": k, "gt": "2D", "miou": r["miou"], "ious": r["ious"]}
                           for k, r in rows.items()]))


def _fail(command: str, exc: Exception) -> int:
    print(f"rwref {command}: error: {exc}", file=sys.stderr)
    return 2


def train_options(args):
    """The TrainOptions of parsed ``rwref train img2occ`` arguments."""
    from .train import TrainOptions
    opts = TrainOptions(steps=args.steps, lr=args.lr, seed=args.seed, val_every=args.val_every,
                        val_samples=args.val_samples,
                        depth_weight=args.depth_weight, threshold=args.threshold,
                        checkpoint_every=args.checkpoint_every,
                        multi_frame=args.multi_frame, neighbour_weight=args.neighbour_weight,
                        neighbour_metric_depth_weight=args.neighbour_metric_depth_weight,
                        stereo=args.stereo)
    if args.paper_loss:
        # Eq. 7 exactly (on more cameras with --multi-frame, which is Eq. 7 there too)
        opts.class_weights = "none"
        opts.depth_net_weight = opts.metric_depth_weight = 0.0
        opts.termination_weight = opts.sem2d_weight = opts.free_space_weight = 0.0
        opts.encoder_steps = 0
    # An option given on the command line wins over --paper-loss: the ablation of
    # docs/results.md adds the extras to Eq. 7 one at a time this way.
    for name in ("class_weights", "encoder_steps", "depth_net_weight", "metric_depth_weight",
                 "termination_weight", "sem2d_weight", "free_space_weight"):
        if getattr(args, name) is not None:
            setattr(opts, name, getattr(args, name))
    return opts


def cmd_train(args) -> int:
    from .train import train_img2occ
    opts = train_options(args)
    try:
        m = train_img2occ(args.data, args.preset, args.out, opts, progress=not args.no_progress)
    except (ValueError, FileNotFoundError, TypeError) as exc:
        return _fail("train img2occ", exc)
    last = m["loss_history"][-1] if m["loss_history"] else float("nan")
    print(f"trained {m['steps']}/{m['total_steps']} steps, final loss {last:.4f}, "
          f"{m['seconds_per_step_this_run']:.2f} s/step; checkpoint {m['checkpoint']}")
    return 0


def cmd_labels(args) -> int:
    from .labels import generate_labels
    try:
        n = generate_labels(args.checkpoint, args.data, args.out, args.split, args.threshold,
                            progress=not args.no_progress, surface_layers=not args.full_blocks)
    except (ValueError, FileNotFoundError, TypeError) as exc:
        return _fail("labels generate", exc)
    print(f"wrote {n} labels.npz files under {args.out}/gts")
    return 0


def cmd_eval(args) -> int:
    from ..core.atomic import atomic_write_json, atomic_write_text
    from .evaluate import evaluate_occ, table_markdown
    try:
        res = evaluate_occ(args.pred, args.data, args.split, args.grid, args.preset)
    except (ValueError, FileNotFoundError, TypeError) as exc:
        return _fail("eval occ", exc)
    label = f"{args.method} ({args.grid}{'' if args.grid == 'occ3d' else ' ' + args.preset})"
    md = table_markdown(res, label)
    print(f"Occ3D mIoU over classes 0-16 inside mask_camera, {res['samples']} {args.split} "
          f"samples, grid {args.grid}: {100 * res['miou']:.2f}")
    print(md)
    if args.out_md:
        atomic_write_text(args.out_md, md + "\n")
        ious = _ious_json(res["ious"])
        atomic_write_json(os.path.splitext(args.out_md)[0] + ".json",
                          {"method": label, "split": args.split, "grid": args.grid,
                           "samples": res["samples"], "miou": float(res["miou"]),
                           "iou_per_class": ious, "confusion": res["conf"].tolist()})
    return 0


def cmd_eval_sources(args) -> int:
    from ..data.classes import OCC3D_CLASSES
    from ..core.atomic import atomic_write_json
    from .studies.carve import source_study
    try:
        res = source_study(args.checkpoint, args.data, args.split,
                           progress=not args.no_progress)
    except (ValueError, FileNotFoundError, TypeError) as exc:
        return _fail("eval occ-sources", exc)
    _print_rows(res["rules"], f"{res['samples']} {args.split} samples; the carvings use the "
                "pixels the 2D labels supervise:")
    pc = res["per_class"]
    print("\nper LiDAR class, at its supervised pixels: pixels, rendered class = LiDAR class, "
          "median relative error of the rendered depth, share within 10 %")
    for c in range(len(pc["pixels"])):
        if pc["pixels"][c]:
            print(f"  {OCC3D_CLASSES[c]:<20} {pc['pixels'][c]:>8}  {pc['class_agreement'][c]:.2f}"
                  f"  {pc['median_rel_depth_error'][c]:.3f}  {pc['within_10pct'][c]:.2f}")
    if args.out:
        atomic_write_json(args.out, {
            "checkpoint": os.path.abspath(args.checkpoint), "split": args.split,
            "samples": res["samples"], "threshold": res["threshold"],
            "rules": {k: {"miou": r["miou"], "iou_per_class": _ious_json(r["ious"])}
                      for k, r in res["rules"].items()},
            "per_class": res["per_class"]})
    return 0


def cmd_eval_ceiling(args) -> int:
    from ..core.atomic import atomic_write_json
    from .studies.label_ceiling import label_ceiling
    try:
        try:
            frames = [int(k) for k in args.frames.split(",") if k.strip()]
        except ValueError:
            raise ValueError(f"--frames: expected comma-separated integers k >= 0, got "
                             f"{args.frames!r}") from None
        res = label_ceiling(args.checkpoint, args.data, args.split, frames,
                            progress=not args.no_progress)
    except (ValueError, FileNotFoundError, TypeError) as exc:
        return _fail("eval label-ceiling", exc)
    _print_rows(res["rows"], f"{res['samples']} {args.split} samples: the 2D labels' LiDAR "
                "depths and classes carved perfectly")
    if args.out:
        atomic_write_json(args.out, {
            "checkpoint": os.path.abspath(args.checkpoint), "split": args.split,
            "samples": res["samples"],
            "rows": {k: {"k": r["k"], "grid": r["grid"], "miou": r["miou"],
                         "iou_per_class": _ious_json(r["ious"])} for k, r in res["rows"].items()}})
    return 0


def cmd_eval_curve(args) -> int:
    from .studies.learning_curve import learning_curve, parse_points
    try:
        curve = learning_curve(args.data, args.preset, args.out, parse_points(args.points),
                               train_options(args), args.split, progress=not args.no_progress,
                               steps=args.steps)
    except (ValueError, FileNotFoundError, TypeError) as exc:
        return _fail("eval learning-curve", exc)
    print(f"Img2Occ label-rule Occ3D mIoU on {args.split} against end-to-end steps:")
    for n, p in curve["points"].items():
        print(f"  {int(n):>6}  {100 * p['miou']:6.2f}  (geometry IoU {100 * p['iou_geometry']:.2f},"
              f" threshold {p['threshold']:g})")
    return 0
