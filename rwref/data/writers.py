"""Write SceneRecordings as a nuScenes v1.0 + lidarseg + Occ3D data set (official layout).

    write_dataset(recordings, out_dir, version="v1.0-mini",
                  split={"train": [...names], "val": [...names]})

produces::

    out_dir/<version>/{13 tables}.json + lidarseg.json
    out_dir/samples/CAM_*/<log>__CAM_*__<us>.jpg      (keyframes only; JPEG q95, 4:4:4)
    out_dir/samples/LIDAR_TOP/<log>__LIDAR_TOP__<us>.pcd.bin
    out_dir/lidarseg/<version>/<lidar sample_data token>_lidarseg.bin
    out_dir/maps/<map token>.png                       (a blank semantic prior)
    out_dir/gts/<scene>/<sample token>/labels.npz      (Occ3D)
    out_dir/annotations.json                           (Occ3D)
    out_dir/imgs -> samples                            (symlink: Occ3D's image folder)
    out_dir/labels2d/<H>x<W>/<sample token>.npz        (if labels2d_hw is given)
    out_dir/rwref_manifest.json

Determinism: tokens are md5 hashes of descriptive names and indices
(``token("sample", scene, k)``), never of float values; table JSON is written with sorted
keys (annotations.json keeps its samples in time order, as Occ3D's layout requires), npz
members carry a fixed timestamp, so the same recordings always give byte-identical files
(for fixed numpy/OpenCV/zlib builds).

Portability across CPUs: every float in the tables and in annotations.json is rounded to
8 significant digits, and every rotation written with one sign
(``rwref/data/table_precision.py`` says why 8).
Atomicity: everything goes into a hidden temporary folder beside ``out_dir`` that is
renamed onto ``out_dir`` only at the end; a crash leaves no half-written data set.

Synthetic-only simplifications (documented, not hidden): all sensors of a keyframe
share its timestamp and ego pose; there are no sweeps or radars; ``visibility`` is
not computed and every box gets token "4" (v80-100); ``num_radar_pts`` is 0.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import shutil
import tempfile

import cv2
import numpy as np

from ..core.checks import check_shape
from .classes import LIDARSEG_CATEGORIES
from .occ3d import gt_relpath, validate_labels, write_labels_npz
from .pointcloud import write_lidar_bin, write_lidarseg_bin
from .recording import CAMERA_NAMES, SceneRecording
from .splits import SPLITS, annotation_split_fields
from .table_precision import table_floats as _table_floats, table_quat as _table_quat
from .transforms import check_rigid, quat_from_yaw, transform_to_quat

__all__ = ["token", "write_dataset", "dump_json", "finalize_dir", "link_imgs", "write_manifest", "JPEG_QUALITY", "LIDAR_CHANNEL",
           "ATTRIBUTES", "VISIBILITIES", "MANIFEST_NAME"]

JPEG_QUALITY = 95
# No chroma subsampling: at 176 x 96 the default 4:2:0 smears colours across object edges,
# which the image encoder would then have to learn around. (OpenCV >= 4.5.5 has the flag.)
JPEG_PARAMS = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]
if hasattr(cv2, "IMWRITE_JPEG_SAMPLING_FACTOR"):
    JPEG_PARAMS += [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444]
LIDAR_CHANNEL = "LIDAR_TOP"
MANIFEST_NAME = "rwref_manifest.json"

# The 8 attributes and 4 visibility levels of nuScenes v1.0 (names as released).
ATTRIBUTES = [
    ("vehicle.moving", "Vehicle is moving."),
    ("vehicle.stopped", "Vehicle, with a driver/rider in/on it, is currently stationary."),
    ("vehicle.parked", "Vehicle is stationary (usually for longer duration) with no immediate "
                       "intent to move."),
    ("cycle.with_rider", "There is a rider on the bicycle or motorcycle."),
    ("cycle.without_rider", "There is NO rider on the bicycle or motorcycle."),
    ("pedestrian.sitting_lying_down", "The human is sitting or lying down."),
    ("pedestrian.standing", "The human is standing."),
    ("pedestrian.moving", "The human is moving."),
]
VISIBILITIES = [("1", "v0-40", "visibility of whole object is between 0 and 40%"),
                ("2", "v40-60", "visibility of whole object is between 40 and 60%"),
                ("3", "v60-80", "visibility of whole object is between 60 and 80%"),
                ("4", "v80-100", "visibility of whole object is between 80 and 100%")]
_MOVING_SPEED = 0.5  # m/s: above it a vehicle is "moving", a pedestrian "moving"


def token(*parts) -> str:
    """Deterministic 32-hex token: md5 of the parts joined by '/'."""
    return hashlib.md5("/".join(str(p) for p in parts).encode()).hexdigest()


def dump_json(obj) -> str:
    """The one JSON style of every file we write: sorted keys, indent 1, newline."""
    return json.dumps(obj, indent=1, sort_keys=True) + "\n"


def _pose(T) -> dict:
    q, t = transform_to_quat(T)
    return {"rotation": _table_quat(q), "translation": _table_floats(t)}


def _attributes_for(category: str, speed: float) -> list:
    """nuScenes attribute names for a box (a speed heuristic; static objects get none)."""
    moving = speed > _MOVING_SPEED
    if category in ("vehicle.bicycle", "vehicle.motorcycle"):
        return ["cycle.with_rider" if moving else "cycle.without_rider"]
    if category.startswith("vehicle."):
        return ["vehicle.moving" if moving else "vehicle.parked"]
    if category.startswith("human.pedestrian."):
        return ["pedestrian.moving" if moving else "pedestrian.standing"]
    return []


def _validate_recording(rec: SceneRecording) -> None:
    where = f"recording {rec.name!r}"
    if not rec.keyframes:
        raise ValueError(f"{where}: has no keyframes")
    ts = [kf.timestamp_us for kf in rec.keyframes]
    if any(b <= a for a, b in zip(ts, ts[1:])):
        raise ValueError(f"{where}: keyframe timestamps must increase")
    names = {n for _, n in LIDARSEG_CATEGORIES}
    for k, kf in enumerate(rec.keyframes):
        at = f"{where} keyframe {k}"
        check_rigid(f"{at} ego_to_global", kf.ego_to_global)
        if [c.name for c in kf.cameras] != list(CAMERA_NAMES):
            raise ValueError(f"{at}: cameras must be {list(CAMERA_NAMES)} in this order, got "
                             f"{[c.name for c in kf.cameras]}")
        for cam in kf.cameras:
            check_shape(f"{at} {cam.name} image", cam.image, (None, None, 3))
            if cam.image.dtype != np.uint8:
                raise ValueError(f"{at} {cam.name} image: expected uint8, got {cam.image.dtype}")
            check_shape(f"{at} {cam.name} K", np.asarray(cam.K), (3, 3))
            check_rigid(f"{at} {cam.name} cam_to_ego", cam.cam_to_ego)
        check_shape(f"{at} lidar points", kf.lidar.points, (None, 5))
        check_shape(f"{at} lidar labels", kf.lidar.labels, (kf.lidar.points.shape[0],))
        check_rigid(f"{at} lidar_to_ego", kf.lidar.lidar_to_ego)
        validate_labels(f"{at} occupancy", kf.occ_semantics, kf.occ_mask_lidar, kf.occ_mask_camera)
        for ag in kf.agents:
            if ag.category not in names:
                raise ValueError(f"{at}: agent {ag.instance_id} has unknown category {ag.category!r}")


class _Tables:
    """Accumulates the records of all tables while the files are written."""

    def __init__(self):
        self.t = {name: [] for name in ("scene", "sample", "sample_data", "calibrated_sensor",
                                        "sensor", "ego_pose", "sample_annotation", "instance",
                                        "category", "attribute", "visibility", "log", "map",
                                        "lidarseg")}
        self._cs_tokens: dict[str, str] = {}   # the record's JSON (rounded values) -> token

    def calibrated_sensor(self, channel: str, T, K=None) -> str:
        """The token of this (channel, pose, K); a new row the first time it is seen.

        The token names the channel and the calibration's index among that channel's
        distinct calibrations (in order of first use), not its float values.
        """
        rec = {"sensor_token": token("sensor", channel), **_pose(T),
               "camera_intrinsic": [] if K is None else [_table_floats(row) for row in K]}
        key = json.dumps(rec, sort_keys=True)
        if key not in self._cs_tokens:
            index = sum(1 for r in self.t["calibrated_sensor"] if r["sensor_token"] == rec["sensor_token"])
            self._cs_tokens[key] = token("calibrated_sensor", channel, index)
            self.t["calibrated_sensor"].append({"token": self._cs_tokens[key], **rec})
        return self._cs_tokens[key]


def _static_tables(tables: _Tables) -> None:
    for ch in list(CAMERA_NAMES) + [LIDAR_CHANNEL]:
        tables.t["sensor"].append({"token": token("sensor", ch), "channel": ch,
                                   "modality": "lidar" if ch == LIDAR_CHANNEL else "camera"})
    for index, name in LIDARSEG_CATEGORIES:
        tables.t["category"].append({"token": token("category", name), "name": name,
                                     "description": f"nuScenes-lidarseg class {name}",
                                     "index": index})
    for name, desc in ATTRIBUTES:
        tables.t["attribute"].append({"token": token("attribute", name), "name": name,
                                      "description": desc})
    for tok, level, desc in VISIBILITIES:
        tables.t["visibility"].append({"token": tok, "level": level, "description": desc})


def _write_scene(rec: SceneRecording, tmp: str, version: str, tables: _Tables,
                 scene_infos: dict) -> None:
    T = tables.t
    scene_tok, log_tok = token("scene", rec.name), token("log", rec.name)
    logfile = f"synth-{rec.name}"
    date = datetime.datetime.fromtimestamp(rec.keyframes[0].timestamp_us / 1e6,
                                           datetime.timezone.utc).strftime("%Y-%m-%d")
    T["log"].append({"token": log_tok, "logfile": logfile, "vehicle": "synth-ego",
                     "date_captured": date, "location": rec.location})
    n = len(rec.keyframes)
    s_tok = [token("sample", rec.name, k) for k in range(n)]
    T["scene"].append({"token": scene_tok, "log_token": log_tok, "nbr_samples": n,
                       "first_sample_token": s_tok[0], "last_sample_token": s_tok[-1],
                       "name": rec.name, "description": rec.description})
    channels = list(CAMERA_NAMES) + [LIDAR_CHANNEL]
    sd_tok = {ch: [token("sample_data", rec.name, k, ch) for k in range(n)] for ch in channels}
    infos = scene_infos.setdefault(rec.name, {})
    ann_by_instance: dict[int, list] = {}

    def link(lst, k):
        return (lst[k - 1] if k > 0 else ""), (lst[k + 1] if k < n - 1 else "")

    for k, kf in enumerate(rec.keyframes):
        prev, nxt = link(s_tok, k)
        T["sample"].append({"token": s_tok[k], "timestamp": int(kf.timestamp_us), "prev": prev,
                            "next": nxt, "scene_token": scene_tok})
        ego = _pose(kf.ego_to_global)
        cam_infos = {}
        for cam in kf.cameras:
            ch = cam.name
            fname = f"samples/{ch}/{logfile}__{ch}__{kf.timestamp_us}.jpg"
            ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(cam.image[..., ::-1]), JPEG_PARAMS)
            if not ok:
                raise RuntimeError(f"OpenCV could not encode {fname}")
            _write_bytes(os.path.join(tmp, fname), buf.tobytes())
            cs_tok = tables.calibrated_sensor(ch, cam.cam_to_ego, cam.K)
            H, W = cam.image.shape[:2]
            _add_sample_data(T, sd_tok[ch], k, n, s_tok[k], cs_tok, kf.timestamp_us, "jpg",
                             H, W, fname, ego)
            cam_infos[ch] = {"img_path": f"{ch}/{os.path.basename(fname)}",
                             "intrinsics": [_table_floats(row) for row in cam.K],
                             "extrinsic": _pose(cam.cam_to_ego), "ego_pose": ego}
        # LiDAR + lidarseg
        fname = f"samples/{LIDAR_CHANNEL}/{logfile}__{LIDAR_CHANNEL}__{kf.timestamp_us}.pcd.bin"
        write_lidar_bin(os.path.join(tmp, fname), kf.lidar.points, atomic=False)
        lid_tok = sd_tok[LIDAR_CHANNEL][k]
        seg_name = f"lidarseg/{version}/{lid_tok}_lidarseg.bin"
        write_lidarseg_bin(os.path.join(tmp, seg_name), kf.lidar.labels,
                           num_points=kf.lidar.points.shape[0], atomic=False)
        T["lidarseg"].append({"token": lid_tok, "sample_data_token": lid_tok, "filename": seg_name})
        cs_tok = tables.calibrated_sensor(LIDAR_CHANNEL, kf.lidar.lidar_to_ego)
        _add_sample_data(T, sd_tok[LIDAR_CHANNEL], k, n, s_tok[k], cs_tok, kf.timestamp_us, "pcd",
                         0, 0, fname, ego)
        # Occ3D ground truth
        gt = gt_relpath(rec.name, s_tok[k])
        write_labels_npz(os.path.join(tmp, gt), kf.occ_semantics, kf.occ_mask_lidar,
                         kf.occ_mask_camera, atomic=False)
        infos[s_tok[k]] = {"timestamp": str(kf.timestamp_us), "camera_sensor": cam_infos,
                           "ego_pose": ego, "gt_path": gt, "prev": prev, "next": nxt}
        # boxes
        for ag in kf.agents:
            ann_by_instance.setdefault(int(ag.instance_id), []).append((k, ag))

    for inst_id in sorted(ann_by_instance):
        items = ann_by_instance[inst_id]
        inst_tok = token("instance", rec.name, inst_id)
        a_tok = [token("sample_annotation", rec.name, k, inst_id) for k, _ in items]
        categories = {ag.category for _, ag in items}
        if len(categories) != 1:
            raise ValueError(f"recording {rec.name!r}: instance {inst_id} changes category "
                             f"{sorted(categories)}")
        for j, (k, ag) in enumerate(items):
            speed = float(np.hypot(*np.asarray(ag.velocity, dtype=np.float64)[:2]))
            T["sample_annotation"].append({
                "token": a_tok[j], "sample_token": s_tok[k], "instance_token": inst_tok,
                "visibility_token": "4",
                "attribute_tokens": [token("attribute", a) for a in _attributes_for(ag.category, speed)],
                "translation": _table_floats(ag.center),
                "size": _table_floats(ag.size),
                "rotation": _table_quat(quat_from_yaw(float(ag.yaw))),
                "prev": a_tok[j - 1] if j > 0 else "",
                "next": a_tok[j + 1] if j < len(items) - 1 else "",
                "num_lidar_pts": int(ag.num_lidar_pts), "num_radar_pts": 0})
        T["instance"].append({"token": inst_tok, "category_token": token("category", items[0][1].category),
                              "nbr_annotations": len(items), "first_annotation_token": a_tok[0],
                              "last_annotation_token": a_tok[-1]})


def _add_sample_data(T, toks, k, n, sample_tok, cs_tok, ts, fmt, H, W, fname, ego) -> None:
    # nuScenes gives every sample_data its own ego_pose, with the same token.
    T["ego_pose"].append({"token": toks[k], "timestamp": int(ts), **ego})
    T["sample_data"].append({
        "token": toks[k], "sample_token": sample_tok, "ego_pose_token": toks[k],
        "calibrated_sensor_token": cs_tok, "timestamp": int(ts), "fileformat": fmt,
        "is_key_frame": True, "height": int(H), "width": int(W), "filename": fname,
        "prev": toks[k - 1] if k > 0 else "", "next": toks[k + 1] if k < n - 1 else ""})


def _write_bytes(path: str, data: bytes) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as f:
        f.write(data)


def _check_split(split, names: list) -> dict:
    if callable(split):
        split = split(list(names))
    if split is None:
        return {"train": list(names), "val": []}
    if set(split) - set(SPLITS):
        raise ValueError(f"split: unknown keys {sorted(set(split) - set(SPLITS))}")
    lists = {s: list(split.get(s, [])) for s in SPLITS}
    listed = lists["train"] + lists["val"] + lists["test"]
    unknown = sorted(set(listed) - set(names))
    if unknown:
        raise ValueError(f"split: scenes {unknown} are not among the recordings")
    if len(set(listed)) != len(listed):
        raise ValueError("split: a scene is listed twice")
    missing = sorted(set(names) - set(listed))
    if missing:
        raise ValueError(f"split: scenes {missing} are in none of train, val and test")
    if not lists["test"]:
        del lists["test"]   # the manifest and annotations.json of a train/val set stay as they were
    return lists


def write_dataset(recordings, out_dir, version: str = "v1.0-mini", split: dict | None = None,
                  labels2d_hw=(), source: dict | None = None, overwrite: bool = False,
                  progress=None) -> str:
    """Write ``recordings`` (an iterable of SceneRecording) to ``out_dir`` atomically.

    The recordings are consumed one at a time (a generator keeps memory flat).
    ``split``: {"train": names, "val": names[, "test": names]} (default: all train), or a
    function of the list of scene names returning one; every scene must be in exactly one. ``labels2d_hw``: image sizes (H, W) at which to precompute the 2D labels.
    ``source``: free-form provenance stored in the manifest. ``overwrite``: replace an
    existing ``out_dir`` (atomically: the old one is moved away only after the new one
    is complete). ``progress``: optional callable(str) for status lines.
    Returns the absolute path of the data set.
    """
    out_dir = os.path.abspath(os.fspath(out_dir))
    if os.path.exists(out_dir) and not overwrite:
        raise FileExistsError(f"{out_dir} exists; pass overwrite=True (--overwrite) to replace it")
    parent = os.path.dirname(out_dir)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix="." + os.path.basename(out_dir) + ".tmp-", dir=parent)
    os.chmod(tmp, 0o755)  # mkdtemp makes it private; a data set folder should be readable
    try:
        tables = _Tables()
        _static_tables(tables)
        scene_infos: dict = {}
        by_location: dict[str, list] = {}
        names, num_samples = [], 0
        for r in recordings:
            if r.name in names:
                raise ValueError(f"write_dataset: scene name {r.name!r} appears twice")
            _validate_recording(r)
            if progress:
                progress(f"writing {r.name}")
            _write_scene(r, tmp, version, tables, scene_infos)
            by_location.setdefault(r.location, []).append(token("log", r.name))
            names.append(r.name)
            num_samples += len(r.keyframes)
        if not names:
            raise ValueError("write_dataset: no recordings")
        split = _check_split(split, names)
        blank = cv2.imencode(".png", np.zeros((8, 8), np.uint8))[1].tobytes()
        for loc in sorted(by_location):
            map_tok = token("map", loc)
            fname = f"maps/{map_tok}.png"
            _write_bytes(os.path.join(tmp, fname), blank)
            tables.t["map"].append({"token": map_tok, "log_tokens": by_location[loc],
                                    "category": "semantic_prior", "filename": fname})
        for name, records in tables.t.items():
            _write_bytes(os.path.join(tmp, version, name + ".json"), dump_json(records).encode())
        ann = {**annotation_split_fields(split), "scene_infos": scene_infos}
        # not dump_json: the samples of a scene must stay in time order (the Occ3D layout);
        # every dict here is built in a fixed order, so the bytes are deterministic anyway
        _write_bytes(os.path.join(tmp, "annotations.json"),
                     (json.dumps(ann, indent=1) + "\n").encode())
        link_imgs(tmp)
        hws = [tuple(int(v) for v in hw) for hw in labels2d_hw]
        if hws:
            from .labels2d import precompute_labels2d  # late import: labels2d reads our output
            for hw in hws:
                if progress:
                    progress(f"2D labels at {hw[0]}x{hw[1]}")
                precompute_labels2d(tmp, version, hw)
        write_manifest(tmp, version, names, split, num_samples, hws, source)
        finalize_dir(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def link_imgs(root: str) -> None:
    """Occ3D's ``imgs/CAM_*/<file>.jpg`` as one relative symlink ``imgs -> samples``."""
    try:
        os.symlink("samples", os.path.join(root, "imgs"), target_is_directory=True)
    except OSError:  # no symlinks (e.g. Windows without privileges): imgs/ is optional for us
        pass


def write_manifest(root: str, version: str, names: list, split: dict, num_samples: int,
                   hws: list, source: dict | None) -> None:
    manifest = {"format": "rwref-nuscenes-occ3d", "format_version": 1, "version": version,
                "scenes": list(names), "split": split, "num_samples": int(num_samples),
                "labels2d_hw": [list(hw) for hw in hws], "source": source or {}}
    _write_bytes(os.path.join(root, MANIFEST_NAME), dump_json(manifest).encode())


def finalize_dir(tmp: str, out_dir: str) -> None:
    """Move the finished ``tmp`` folder onto ``out_dir`` (replacing an old one last)."""
    if os.path.exists(out_dir):
        old = tempfile.mkdtemp(prefix="." + os.path.basename(out_dir) + ".old-",
                               dir=os.path.dirname(out_dir))
        os.rmdir(old)
        os.rename(out_dir, old)
        os.rename(tmp, out_dir)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(tmp, out_dir)
