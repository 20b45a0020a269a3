"""``rwref train world`` and ``rwref eval world``.

    rwref train world --tokens TOKENS --data DATA --preset smoke|tiny --out RUN_DIR [--steps N] [--seed S]
    rwref eval world --checkpoint RUN_DIR --tokens TOKENS --data DATA --out-md results.md
                     [--tokens-camera CAM_TOKENS] [--vae VAE_CKPT] [--split val] [--max-windows N]
                     [--forecast-classes 0-16|1-16] [--collision-box stp3|rotated]

The two metric switches default to what OccWorld's / ST-P3's released evaluation code does
(the paper's numbers): ``--forecast-classes 0-16`` (the forecast mIoU averages "others" too;
``1-16`` leaves it out) and ``--collision-box stp3`` (the ego box unrotated and snapped to the
0.5 m grid; ``rotated`` turns it to each planned segment's heading). Both are named in the
table titles and stored in the results JSON.

Training resumes from RUN_DIR/checkpoint.npz when it exists (same preset, same
tokenizer). The token folders come from ``rwref tokens export`` (the tokenizer run
on ground-truth occupancy, and for the camera row on Img2Occ's predicted labels).
"""

from __future__ import annotations

import json
import sys

from ..cli_args import add_training_arguments, positive_int
from ..data.splits import SPLIT_CHOICES

__all__ = ["register", "cmd_train", "cmd_eval"]


def register(subparsers, groups) -> None:
    t = groups["train"].add_parser("world", help="stage 2: the world model on frozen tokens (Eq. 20)")
    t.add_argument("--tokens", required=True, help="token folder from `rwref tokens export`")
    add_training_arguments(t, data_help="the data set the tokens were exported from",
                           out_help="run folder (resumed if it has a checkpoint)",
                           batch_help="windows")
    t.add_argument("--checkpoint-every", type=positive_int, default=50)
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=cmd_train)

    e = groups["eval"].add_parser("world", help="forecasting (Table 2) and planning (Table 3)")
    e.add_argument("--checkpoint", required=True, help="RUN_DIR or RUN_DIR/checkpoint.npz")
    e.add_argument("--tokens", required=True, help="tokens of ground-truth occupancy (3D-Occ row)")
    e.add_argument("--tokens-camera", default=None,
                   help="tokens of Img2Occ's predicted occupancy (the camera-input row)")
    e.add_argument("--data", required=True)
    e.add_argument("--vae", default=None,
                   help="tokenizer checkpoint (default: the one named in the token folder)")
    e.add_argument("--split", default="val", choices=SPLIT_CHOICES)
    e.add_argument("--max-windows", type=positive_int, default=None)
    e.add_argument("--forecast-classes", default="0-16", choices=("0-16", "1-16"),
                   help="classes averaged by the OccWorld-style forecast mIoU (default 0-16, "
                        "OccWorld's released config; 1-16 leaves out 'others')")
    e.add_argument("--collision-box", default="stp3", choices=("stp3", "rotated"),
                   help="ego box of the collision rate: stp3 (default, ST-P3's unrotated box "
                        "snapped to the BEV grid) or rotated (turned to each segment's heading)")
    e.add_argument("--out-md", required=True, help="markdown results file (a .json goes beside it)")
    e.add_argument("--no-progress", action="store_true")
    e.set_defaults(func=cmd_eval)


def _fail(cmd: str, exc: Exception) -> int:
    print(f"rwref {cmd}: error: {exc}", file=sys.stderr)
    return 2


def cmd_train(args) -> int:
    from .train import train_run
    if args.steps is not None and args.steps < 1:
        return _fail("train world", ValueError(f"--steps must be >= 1, got {args.steps}"))
    try:
        metrics = train_run(args.tokens, args.data, args.preset, args.out, steps=args.steps,
                            seed=args.seed, batch_size=args.batch, lr=args.lr,
                            progress=not args.no_progress, checkpoint_every=args.checkpoint_every)
    except (ValueError, FileNotFoundError, TypeError) as exc:
        return _fail("train world", exc)
    print(json.dumps(metrics, indent=1))
    return 0


def cmd_eval(args) -> int:
    from .evaluate import evaluate_run
    try:
        evaluate_run(args.checkpoint, args.tokens, args.data, args.out_md,
                     camera_tokens_dir=args.tokens_camera, vae_checkpoint=args.vae,
                     split=args.split, max_windows=args.max_windows,
                     progress=not args.no_progress, forecast_classes=args.forecast_classes,
                     collision_box=args.collision_box)
    except (ValueError, FileNotFoundError, TypeError) as exc:
        return _fail("eval world", exc)
    with open(args.out_md) as f:
        print(f.read())
    return 0
