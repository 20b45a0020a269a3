"""``rwref train vae``, ``rwref eval vae`` and ``rwref tokens export``.

    rwref train vae --data DIR --preset tiny --variant amvae --out RUN_DIR [--steps N] [--seed S]
        [--batch B] [--lr LR] [--downsample F] [--latent-channels C] [--codebook-size K]
        [--attention] [--restart-dead EVERY] [--encoder 2d|3d] [--trunks shared|separate]
    rwref eval vae --checkpoint RUN/checkpoint.npz [more ...] --data DIR [--split val] [--out JSON]
    rwref tokens export --checkpoint CKPT --data DIR --out DIR [--split all] [--overwrite]

Training resumes from RUN_DIR/checkpoint.npz when it exists (same variant, preset and
sizes, or a clear error). ``eval vae`` with several checkpoints also prints the
paper's Table 6 (ablation) and Table 4 (tokenizer settings) rows for them.
"""

from __future__ import annotations

import os
import sys

from ..cli_args import add_training_arguments, nonneg_int, positive_int
from ..data.splits import SPLIT_CHOICES
from .tokenizer_config import ENCODERS, TRUNKS
from .variants import VARIANTS

__all__ = ["register"]


def register(subparsers, groups) -> None:
    t = groups["train"].add_parser("vae", help="train the AM-VAE scene tokenizer or an ablation")
    add_training_arguments(t, data_help="data set folder (rwref data synth/convert)",
                           out_help="run folder: checkpoint.npz and metrics.json",
                           batch_help="samples")
    t.add_argument("--variant", default="amvae", choices=sorted(VARIANTS))
    t.add_argument("--downsample", type=positive_int, default=None, help="grid -> latent factor (power of 2)")
    t.add_argument("--latent-channels", type=positive_int, default=None, help="G D channels per latent cell")
    t.add_argument("--codebook-size", type=positive_int, default=None, help="K (every codebook)")
    t.add_argument("--groups", type=positive_int, default=None,
                   help="G code indices per latent cell (split between the passes of an "
                        "air-mask variant); D stays the preset's unless --latent-channels")
    t.add_argument("--attention", action="store_true", help="spatial attention at latent resolution")
    t.add_argument("--nair-target", default=None, choices=("non_air", "all"),
                   help="voxels that score the non-air head of an air-mask variant: non_air "
                        "(default, DESIGN.md §5: Eq. 14 reconstructs the non-air voxels) or all "
                        "(the earlier reading, an ablation)")
    t.add_argument("--encoder", default=None, choices=ENCODERS,
                   help="2d (default): class embedding folded into channels, 2D trunk "
                        "(OccWorld); 3d: a 3D-convolution stem over (X, Y, Z) before the fold "
                        "and its mirror before the head (paper §III-B)")
    t.add_argument("--trunks", default=None, choices=TRUNKS,
                   help="shared (default): one encoder/decoder trunk for the air and non-air "
                        "passes; separate: one trunk per pass (the paper's \"two distinct "
                        "VQ-VAEs\"; air-mask variants only)")
    t.add_argument("--restart-dead", type=nonneg_int, default=0, metavar="EVERY",
                   help="restart dead codes every EVERY steps (default 0: off)")
    t.add_argument("--checkpoint-every", type=positive_int, default=50)
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(func=cmd_train)

    e = groups["eval"].add_parser("vae", help="tokenizer reconstruction mIoU (Occ3D and OccWorld)")
    e.add_argument("--checkpoint", required=True, nargs="+")
    e.add_argument("--data", required=True)
    e.add_argument("--split", default="val", choices=SPLIT_CHOICES)
    e.add_argument("--variant", default=None, choices=sorted(VARIANTS),
                   help="fail unless the checkpoint is this variant")
    e.add_argument("--out", default=None, help="write the metrics (a list, one per checkpoint) as JSON")
    e.set_defaults(func=cmd_eval)

    k = subparsers.add_parser("tokens", help="scene tokens of a trained tokenizer")
    ksp = k.add_subparsers(dest="tokens_command", metavar="SUBCOMMAND")
    x = ksp.add_parser("export", help="write every sample's code indices, one .npz per scene")
    x.add_argument("--checkpoint", required=True)
    x.add_argument("--data", required=True)
    x.add_argument("--out", required=True)
    x.add_argument("--split", default="all", choices=SPLIT_CHOICES)
    x.add_argument("--variant", default=None, choices=sorted(VARIANTS),
                   help="fail unless the checkpoint is this variant")
    x.add_argument("--overwrite", action="store_true")
    x.set_defaults(func=cmd_tokens_export)
    k.set_defaults(func=lambda args: (k.print_help(), 0)[1])


def _fail(command: str, exc: Exception) -> int:
    print(f"rwref {command}: error: {exc}", file=sys.stderr)
    return 2


def cmd_train(args) -> int:
    from .train import train_tokenizer
    overrides = {k: v for k, v in (("downsample", args.downsample),
                                   ("codebook_size", args.codebook_size),
                                   ("groups", args.groups),
                                   ("nair_target", args.nair_target),
                                   ("encoder", args.encoder),
                                   ("trunks", args.trunks)) if v is not None}
    if args.attention:
        overrides["attention"] = True
    try:
        m = train_tokenizer(args.data, args.preset, args.variant, args.out, steps=args.steps,
                            seed=args.seed, batch_size=args.batch, lr=args.lr,
                            overrides=overrides, latent_channels=args.latent_channels,
                            restart_dead=args.restart_dead,
                            checkpoint_every=args.checkpoint_every,
                            progress=not args.no_progress)
    except (ValueError, TypeError, FileNotFoundError, KeyError) as exc:
        return _fail("train vae", exc)
    usage = ", ".join(f"{k}: perplexity {v['perplexity']:.1f}/{v['K']}, {v['dead']} dead"
                      for k, v in m["codebook_usage_train"].items())
    t = m["tokenizer"]
    print(f"trained {args.variant} ({t['encoder']} encoder, {t['trunks']} trunks, "
          f"{m['parameter_counts']['total']} parameters) to step {m['steps']}: loss "
          f"{m['final_loss']:.4f}, {m['seconds_per_step']:.3f} s/step; {usage}")
    print(f"wrote {os.path.join(args.out, 'checkpoint.npz')} and metrics.json")
    return 0


def _setting(meta: dict) -> str:
    t = meta["tokenizer"]
    h = -(-t["grid"][0] // t["downsample"])
    return f"({h}^2, {t['groups'] * t['code_dim']}, {t['codebook_size']})"


def cmd_eval(args) -> int:
    from ..config import get_preset
    from ..eval.paper_tables import WHY_DIFFERENT, paper_ablation_rows, paper_settings_rows
    from ..eval.tables import ablation_table, settings_table
    from ..core.atomic import atomic_write_json

    from .data import load_occupancy
    from .evaluate import evaluate_reconstruction
    from .model import parameter_counts
    from .run_files import load_tokenizer
    from .studies import hyper_table
    from .variants import get_variant

    results, cache = [], {}
    try:
        for path in args.checkpoint:
            model, meta = load_tokenizer(path, args.variant)
            if meta["preset"] not in cache:
                cache[meta["preset"]] = load_occupancy(args.data, get_preset(meta["preset"]),
                                                       args.split)
            r = evaluate_reconstruction(model, cache[meta["preset"]])
            r.update(checkpoint=os.path.abspath(path), preset=meta["preset"],
                     setting=_setting(meta), split=args.split, steps=meta.get("step"),
                     seed=meta.get("seed"), encoder=model.cfg.encoder, trunks=model.cfg.trunks,
                     parameters=parameter_counts(model)["total"])
            results.append(r)
            print(f"{path}: {r['variant']} {r['setting']} Occ3D mIoU (mask_camera) "
                  f"{100 * r['miou_occ3d']:.2f}  OccWorld mIoU {100 * r['miou_occworld']:.2f} "
                  f"IoU {100 * r['iou_occworld']:.2f}")
    except (ValueError, TypeError, FileNotFoundError, KeyError) as exc:
        return _fail("eval vae", exc)
    if len(results) > 1:
        rows = [{"air_mask": get_variant(r["variant"]).air_mask,
                 "separate": get_variant(r["variant"]).separate_codebooks,
                 "miou": r["miou_occ3d"], "method": f"rwref, {r['preset']}, seed {r['seed']}"}
                for r in results]
        print("\nTable 6 (reconstruction, Occ3D mIoU):\n"
              + ablation_table(rows + paper_ablation_rows()))
        print("\nTable 4 settings (reconstruction):\n" + hyper_table(results))
        print("\nTable 4 in the paper (forecasting mIoU and planning L2 per setting; rwref "
              "scores these settings by reconstruction):\n" + settings_table(paper_settings_rows()))
        print("\n" + WHY_DIFFERENT)
    if args.out:
        atomic_write_json(args.out, results)
        print(f"wrote {args.out}")
    return 0


def cmd_tokens_export(args) -> int:
    from ..config import get_preset

    from .data import load_occupancy
    from .run_files import load_tokenizer
    from .tokens import export_tokens

    try:
        model, meta = load_tokenizer(args.checkpoint, args.variant)
        data = load_occupancy(args.data, get_preset(meta["preset"]), args.split)
        index = export_tokens(model, meta, data, args.out, checkpoint_path=args.checkpoint,
                              overwrite=args.overwrite)
    except (ValueError, TypeError, FileNotFoundError, KeyError) as exc:
        return _fail("tokens export", exc)
    frames = sum(s["frames"] for s in index["scenes"].values())
    print(f"wrote {len(index['scenes'])} scene token files ({frames} frames, G={index['groups']}, "
          f"K={index['codebook_size']}, latent {index['latent_hw']}) to {args.out}")
    return 0
