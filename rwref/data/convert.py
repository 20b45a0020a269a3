"""Real nuScenes(-mini) + Occ3D(-mini) folders -> the layout rwref trains on.

    rwref data convert --nuscenes /data/nuscenes --occ3d /data/Occ3D/mini --out DIR

Inputs: a nuScenes root with ``<version>/`` tables (and nuScenes-lidarseg installed:
``lidarseg.json`` and the lidarseg category.json), ``samples/``, ``lidarseg/``,
``maps/``; and an Occ3D folder with ``gts/`` and ``annotations.json``.

Output: the same layout ``write_dataset`` produces for the synthetic world. The tables
and ``annotations.json`` are copied; the keyframe files of the scenes in Occ3D's
splits, the lidarseg labels, the maps and the ``labels.npz`` files are linked (absolute
symlinks by default, or hard links, or copies); the 2D labels are precomputed at the
preset image size. Everything is validated first (tables, token references, the file
of every needed keyframe, LiDAR/label point counts, every ``labels.npz``), and the
output is built in a temporary folder renamed into place at the end.

Sweeps are not linked: the tables still list them, but rwref reads keyframes only.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile

from ..config import OCC3D_GRID, Preset
from .axis_order import AxisOrderTally, lidar_reference
from .labels2d import labelled_keyframe_points, precompute_labels2d
from .nuscenes_tables import NuScenesDB, NuScenesFormatError
from .occ3d import read_annotations, read_labels_npz
from .recording import CAMERA_NAMES
from .splits import annotation_split_fields, split_lists, split_scenes
from .writers import finalize_dir, link_imgs, write_manifest

__all__ = ["convert_dataset", "LINK_MODES"]

LINK_MODES = ("symlink", "hardlink", "copy")

# Ground-truth grids checked for x/y order against their LiDAR points (axis_order.py):
# a swap shows on every sample (class-aware IoU ~0.85 as given, ~0.2 swapped), so a few
# samples decide it without reading every point cloud twice.
AXIS_CHECK_SAMPLES = 3


def _place(src: str, dst: str, mode: str) -> None:
    os.makedirs(os.path.dirname(dst), exist_ok=True)
    if mode == "symlink":
        os.symlink(os.path.abspath(src), dst)
    elif mode == "hardlink":
        os.link(src, dst)
    else:
        shutil.copyfile(src, dst)


def _need_file(path: str, what: str) -> str:
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{what} not found: {path}")
    return path


def convert_dataset(nuscenes_root, occ3d_root, out_dir, preset: Preset,
                    version: str = "v1.0-mini", mode: str = "symlink", overwrite: bool = False,
                    skip_missing_scenes: bool = False, progress=None) -> str:
    """Validate and assemble; returns the absolute output path. See the module docstring.

    ``skip_missing_scenes``: drop scenes that annotations.json lists but the nuScenes
    tables lack (e.g. a trainval annotations.json used with nuScenes-mini) instead of
    failing; the copied annotations.json then lists only the kept scenes.
    """
    if mode not in LINK_MODES:
        raise ValueError(f"mode must be one of {LINK_MODES}, got {mode!r}")
    nuscenes_root, occ3d_root = os.fspath(nuscenes_root), os.fspath(occ3d_root)
    out_dir = os.path.abspath(os.fspath(out_dir))
    if os.path.exists(out_dir) and not overwrite:
        raise FileExistsError(f"{out_dir} exists; pass --overwrite to replace it")
    say = progress or (lambda msg: None)

    say("checking nuScenes tables")
    db = NuScenesDB(nuscenes_root, version)
    if not db.has_table("lidarseg"):
        raise NuScenesFormatError(f"{db.table_root}: no lidarseg.json; install nuScenes-lidarseg")
    db.merge_lut()
    ann_path = os.path.join(occ3d_root, "annotations.json")
    ann = read_annotations(ann_path)
    known = {sc.name for sc in db.scenes}
    if skip_missing_scenes:
        dropped = [n for n in split_scenes(ann, "all") if n not in known]
        if dropped:
            say(f"skipping {len(dropped)} scenes not in {db.table_root}: {dropped[:5]}...")
        kept = {s: [n for n in names if n in known] for s, names in split_lists(ann).items()}
        ann = {**ann, **annotation_split_fields(kept)}   # same keys, same order
        if not kept["test"]:
            ann.pop("test_split", None)
        ann["scene_infos"] = {n: ann["scene_infos"][n] for n in split_scenes(ann, "all")}
    scenes = split_scenes(ann, "all")
    if not scenes:
        raise ValueError(f"{ann_path}: no scenes in train_split/val_split (that the tables know)")

    files = []  # (source path, path relative to the output root)
    num_samples = 0
    axes, axes_checked = AxisOrderTally(), 0
    for name in scenes:
        say(f"checking {name}")
        try:
            scene = db.scene_by_name(name)
        except NuScenesFormatError as e:
            raise NuScenesFormatError(f"{ann_path} lists scene {name!r} but {e}") from None
        infos = ann["scene_infos"][name]
        for s in db.scene_samples(scene.token):
            if s.token not in infos:
                raise ValueError(f"{ann_path}: scene {name!r} has no entry for sample {s.token!r}")
            for ch in list(CAMERA_NAMES) + ["LIDAR_TOP"]:
                sd = db.sample_data_for(s.token, ch)
                files.append((_need_file(db.path(sd), f"{ch} keyframe file"), sd.filename))
            lid = db.sample_data_for(s.token, "LIDAR_TOP")
            seg = db.lidarseg_for(lid.token)
            seg_path = _need_file(os.path.join(nuscenes_root, seg.filename), "lidarseg file")
            n_pts, rem = divmod(os.path.getsize(db.path(lid)), 20)
            if rem or os.path.getsize(seg_path) != n_pts:
                raise ValueError(f"{seg_path}: {os.path.getsize(seg_path)} labels for "
                                 f"{db.path(lid)} with {os.path.getsize(db.path(lid)) / 20} points")
            files.append((seg_path, seg.filename))
            gt = infos[s.token]["gt_path"]
            gt_src = os.path.join(occ3d_root, gt)
            labels = read_labels_npz(gt_src)
            if axes_checked < AXIS_CHECK_SAMPLES:
                ref, seen = lidar_reference(*labelled_keyframe_points(db, s.token), OCC3D_GRID)
                axes.add(labels.semantics, ref, seen)
                axes_checked += 1
            files.append((gt_src, gt))
            num_samples += 1
    axes.check(f"{occ3d_root}: the labels.npz files, checked against the LiDAR points of "
               f"the first {axes_checked} samples,")
    for m in db.tables["map"]:
        files.append((_need_file(os.path.join(nuscenes_root, m.filename), "map file"), m.filename))

    parent = os.path.dirname(out_dir)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix="." + os.path.basename(out_dir) + ".tmp-", dir=parent)
    os.chmod(tmp, 0o755)
    try:
        say(f"placing {len(files)} files ({mode})")
        os.makedirs(os.path.join(tmp, version))
        for fn in sorted(os.listdir(db.table_root)):
            if fn.endswith(".json"):
                shutil.copyfile(os.path.join(db.table_root, fn), os.path.join(tmp, version, fn))
        if skip_missing_scenes:
            with open(os.path.join(tmp, "annotations.json"), "w") as f:
                json.dump(ann, f, indent=1)
        else:
            shutil.copyfile(ann_path, os.path.join(tmp, "annotations.json"))
        for src, rel in files:
            _place(src, os.path.join(tmp, rel), mode)
        link_imgs(tmp)
        hw = tuple(preset.images.hw)
        say(f"2D labels at {hw[0]}x{hw[1]}")
        precompute_labels2d(tmp, version, hw, db=NuScenesDB(tmp, version), scenes=scenes)
        split = {s: names for s, names in split_lists(ann).items() if s != "test" or names}
        write_manifest(tmp, version, scenes, split, num_samples, [hw],
                       {"kind": "converted", "nuscenes": os.path.abspath(nuscenes_root),
                        "occ3d": os.path.abspath(occ3d_root), "mode": mode,
                        "preset": preset.name})
        finalize_dir(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir
