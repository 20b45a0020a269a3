"""``rwref data ...``: make, convert and inspect data sets.

    rwref data synth --preset tiny --out tiny_data/generated/tiny --seed 0 [--scenes N]
    rwref data convert --nuscenes DIR --occ3d DIR --out DIR [--preset tiny] [--mode symlink]
    rwref data labels2d DIR [--preset tiny]        (precompute the 2D-label cache)
    rwref data checksum DIR [--write FILE | --check FILE [--strict]]
    rwref data info DIR

Every command that writes builds its output in a temporary folder and renames it into
place at the end, so an interrupted run leaves nothing half-written (re-run it).
"""

from __future__ import annotations

import os
import sys

import numpy as np

from ..cli_args import nonneg_int, positive_int
from ..config import PRESETS, get_preset

__all__ = ["register", "synth_split"]


def register(subparsers) -> None:
    p = subparsers.add_parser("data", help="make, convert and inspect nuScenes/Occ3D-style data sets")
    sp = p.add_subparsers(dest="data_command", metavar="SUBCOMMAND")

    s = sp.add_parser("synth", help="generate the synthetic world and write it as nuScenes + Occ3D")
    s.add_argument("--preset", default="tiny", choices=sorted(PRESETS))
    s.add_argument("--out", required=True, help="output folder (must not exist unless --overwrite)")
    s.add_argument("--seed", type=nonneg_int, default=0)
    s.add_argument("--scenes", type=positive_int, default=None, help="number of scenes (default: preset's)")
    s.add_argument("--version", default="v1.0-mini")
    s.add_argument("--overwrite", action="store_true")
    s.set_defaults(func=cmd_synth)

    c = sp.add_parser("convert", help="real nuScenes + Occ3D folders -> rwref's layout")
    c.add_argument("--nuscenes", required=True, help="nuScenes root (with <version>/, samples/, lidarseg/)")
    c.add_argument("--occ3d", required=True, help="Occ3D folder with gts/ and annotations.json")
    c.add_argument("--out", required=True)
    c.add_argument("--version", default="v1.0-mini")
    c.add_argument("--preset", default="tiny", choices=sorted(PRESETS),
                   help="image size of the precomputed 2D labels")
    c.add_argument("--mode", default="symlink", choices=("symlink", "hardlink", "copy"))
    c.add_argument("--overwrite", action="store_true")
    c.add_argument("--skip-missing-scenes", action="store_true",
                   help="drop scenes that annotations.json lists but the tables lack")
    c.set_defaults(func=cmd_convert)

    lab = sp.add_parser("labels2d", help="precompute the 2D LiDAR labels at a preset's image size")
    lab.add_argument("dir")
    lab.add_argument("--preset", default="tiny", choices=sorted(PRESETS))
    lab.add_argument("--aggregate", type=nonneg_int, default=0,
                     help="add static points of this many keyframes before/after")
    lab.set_defaults(func=cmd_labels2d)

    k = sp.add_parser("checksum", help="sha256 of every file (write or check a checksum file)",
                      description="--check compares byte by byte (strict) and, where bytes "
                                  "differ and FILE's .digest.npz is beside it, by content "
                                  "within stated tolerances (portable: another CPU's last "
                                  "bits); exit 0 if either holds, 1 if neither does.")
    k.add_argument("dir")
    g = k.add_mutually_exclusive_group()
    g.add_argument("--write", metavar="FILE",
                   help="write the checksums to FILE and the content digest beside it")
    g.add_argument("--check", metavar="FILE", help="compare with FILE; exit 1 on a real difference")
    k.add_argument("--strict", action="store_true",
                   help="with --check: exit 1 unless every file is byte-identical")
    k.set_defaults(func=cmd_checksum)

    i = sp.add_parser("info", help="counts of scenes and samples, class histogram")
    i.add_argument("dir")
    i.set_defaults(func=cmd_info)
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])


def synth_split(names: list, val_scenes: int, test_scenes: int = 0) -> dict:
    """The last ``test_scenes`` scenes are test, the ``val_scenes`` before them validation.

    At least one scene stays train. Scenes are generated one by one from (preset, seed,
    index), so adding test scenes at the end leaves the train and val scenes as they were.
    """
    n = len(names)
    n_test = min(max(test_scenes, 0), max(n - 1, 0))
    n_val = min(max(val_scenes, 0), max(n - 1 - n_test, 0))
    split = {"train": names[:n - n_val - n_test], "val": names[n - n_val - n_test:n - n_test]}
    if n_test:
        split["test"] = names[n - n_test:]
    return split


def cmd_synth(args) -> int:
    from tqdm import tqdm
    from .writers import write_dataset
    try:
        from .synth.generate import generate_scene
    except ImportError as e:
        print(f"rwref data synth: the synthetic world is not available ({e})", file=sys.stderr)
        return 2
    preset = get_preset(args.preset)
    n = preset.data.num_scenes if args.scenes is None else args.scenes
    if n < 1:
        print("rwref data synth: --scenes must be >= 1", file=sys.stderr)
        return 2
    bar = tqdm(total=n, desc="scenes", unit="scene")

    def recordings():
        for k in range(n):
            yield generate_scene(preset, args.seed, k)
            bar.update(1)

    # The split needs the scene names, known only once generated: pass a function of them.
    def split(all_names):
        return synth_split(all_names, preset.data.val_scenes, preset.data.test_scenes)

    try:
        out = write_dataset(recordings(), args.out, version=args.version, split=split,
                            labels2d_hw=[preset.images.hw],
                            source={"kind": "synthetic", "preset": preset.name, "seed": args.seed,
                                    "scenes": n},
                            overwrite=args.overwrite, progress=bar.set_postfix_str)
    except FileExistsError as e:
        print(f"rwref data synth: {e}", file=sys.stderr)
        return 2
    finally:
        bar.close()
    print(f"wrote {out}")
    return 0


def cmd_convert(args) -> int:
    from .convert import convert_dataset
    try:
        out = convert_dataset(args.nuscenes, args.occ3d, args.out, get_preset(args.preset),
                              version=args.version, mode=args.mode, overwrite=args.overwrite,
                              skip_missing_scenes=args.skip_missing_scenes, progress=lambda m: print(m, file=sys.stderr))
    except (FileExistsError, FileNotFoundError, ValueError) as e:
        print(f"rwref data convert: {e}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


def cmd_labels2d(args) -> int:
    from tqdm import tqdm
    from .dataset import detect_version
    from .labels2d import precompute_labels2d
    from .nuscenes_tables import NuScenesDB
    preset = get_preset(args.preset)
    try:
        version = detect_version(args.dir)
        db = NuScenesDB(args.dir, version)
        total = sum(s.nbr_samples for s in db.scenes)
        with tqdm(total=total, desc="labels2d", unit="sample") as bar:
            n = precompute_labels2d(args.dir, version, preset.images.hw, aggregate=args.aggregate,
                                    db=db, progress=lambda: bar.update(1))
    except (FileNotFoundError, ValueError) as e:      # NuScenesFormatError is a ValueError
        print(f"rwref data labels2d: {e}", file=sys.stderr)
        return 2
    print(f"wrote {n} label files at {preset.images.hw[0]}x{preset.images.hw[1]}")
    return 0


def cmd_checksum(args) -> int:
    from ..core.atomic import atomic_write_text, is_inside
    from .checksums import dataset_checksums, format_checksums, parse_checksums
    from .portable import build_digest, digest_path_for, read_digest, verify_dataset, write_digest
    if args.strict and not args.check:
        print("rwref data checksum: --strict needs --check FILE", file=sys.stderr)
        return 2
    for path in (args.write, args.check):
        if path and is_inside(path, args.dir):
            print(f"rwref data checksum: {path} lies inside the data set {args.dir}; "
                  f"write or read checksum files outside it", file=sys.stderr)
            return 2
    try:
        sums = dataset_checksums(args.dir)
    except FileNotFoundError as e:
        print(f"rwref data checksum: {e}", file=sys.stderr)
        return 2
    if args.write:
        from tqdm import tqdm
        with tqdm(total=len(sums), desc="digest", unit="file") as bar:
            meta, arrays = build_digest(args.dir, sums, progress=lambda: bar.update(1))
        digest = digest_path_for(args.write)
        write_digest(digest, meta, arrays)
        atomic_write_text(args.write, format_checksums(sums))
        print(f"wrote {len(sums)} checksums to {args.write} and their digest to {digest}")
        return 0
    if not args.check:
        sys.stdout.write(format_checksums(sums))
        return 0
    try:
        with open(args.check, "rb") as f:
            raw = f.read()
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise ValueError(f"{args.check}: not a text checksum file (not UTF-8)") from None
        expected = parse_checksums(text, args.check)
        digest_file = digest_path_for(args.check)
        digest = read_digest(digest_file) if os.path.isfile(digest_file) else None
    except FileNotFoundError:
        print(f"rwref data checksum: checksum file not found: {args.check}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as e:
        print(f"rwref data checksum: {e}", file=sys.stderr)
        return 2
    report = verify_dataset(args.dir, expected, None if args.strict else digest)
    for d in report.strict_diffs[:20]:
        print(d)
    for line in report.lines():
        print(line)
    if args.strict and not report.strict_ok:
        print(f"{len(report.strict_diffs)} difference(s) against {args.check} (--strict)",
              file=sys.stderr)
        return 1
    if not report.ok:
        print(f"{len(report.strict_diffs)} difference(s) against {args.check}"
              + ("" if report.portable_checked else f" and no digest ({digest_file}) to check "
                                                     f"their contents"), file=sys.stderr)
        return 1
    return 0


def dataset_summary(root) -> dict:
    """Counts and the Occ3D class histogram (all voxels, and inside mask_camera)."""
    from .classes import NUM_OCC3D_CLASSES
    from .dataset import detect_version
    from .nuscenes_tables import NuScenesDB
    from .occ3d import read_annotations, read_labels_npz
    from .splits import split_lists
    version = detect_version(root)
    db = NuScenesDB(root, version)
    ann = read_annotations(os.path.join(root, "annotations.json"))
    hist = np.zeros(NUM_OCC3D_CLASSES, np.int64)
    hist_cam = np.zeros(NUM_OCC3D_CLASSES, np.int64)
    per_split = {}
    for split, names in split_lists(ann).items():
        if split == "test" and not names:
            continue
        samples = 0
        for name in names:
            for tok, info in ann["scene_infos"][name].items():
                lab = read_labels_npz(os.path.join(root, info["gt_path"]))
                hist += np.bincount(lab.semantics.ravel(), minlength=NUM_OCC3D_CLASSES)
                hist_cam += np.bincount(lab.semantics[lab.mask_camera != 0],
                                        minlength=NUM_OCC3D_CLASSES)
                samples += 1
        per_split[split] = {"scenes": len(names), "samples": samples}
    return {"version": version, "scenes": len(db.scenes), "samples": len(db.tables["sample"]),
            "annotations": len(db.tables["sample_annotation"]), "split": per_split,
            "hist": hist, "hist_camera": hist_cam}


def cmd_info(args) -> int:
    from .classes import OCC3D_CLASSES
    try:
        info = dataset_summary(args.dir)
    except (FileNotFoundError, ValueError) as e:
        print(f"rwref data info: {e}", file=sys.stderr)
        return 2
    print(f"{args.dir}: {info['version']}, {info['scenes']} scenes, {info['samples']} samples, "
          f"{info['annotations']} boxes")
    for split, c in info["split"].items():
        print(f"  {split}: {c['scenes']} scenes, {c['samples']} samples")
    tot, tot_cam = max(info["hist"].sum(), 1), max(info["hist_camera"].sum(), 1)
    print(f"  {'class':<22}{'voxels':>12}{'%':>8}{'in mask_camera %':>18}")
    for c, name in enumerate(OCC3D_CLASSES):
        print(f"  {c:>2} {name:<19}{info['hist'][c]:>12}{100 * info['hist'][c] / tot:>8.3f}"
              f"{100 * info['hist_camera'][c] / tot_cam:>18.3f}")
    return 0
