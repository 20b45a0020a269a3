"""Per-file sketches of a data set: what the portable check compares when bytes differ.

A regenerated synthetic set can differ from the published one in its last bits when it
was made on another CPU (``rwref/data/pmath.py``, ``rwref/data/portable.py``). The
byte checksum then fails although the data are the same to any precision that matters.
A sketch keeps, per file, the few numbers that tell "the same data up to last-bit
effects" from "different data", small enough to commit for all 4,000 files of the tiny
set (the files themselves are not committed):

==============  ========================================  =================================
file            sketch                                     "the same" means
==============  ========================================  =================================
``*.json``      per block of 16 rows: a 32-bit hash of     every block equal at 6 digits;
                the rows with floats at 8 significant      blocks that differ only at 8
                digits (as written) and at 6               digits are last-digit flips
``labels.npz``  per array: shape, value histogram and      changed voxels (lower bound
(Occ3D)         per-value sums of the x, y, z indices      from the sketch) <= FRACTION
                                                           (masks: MASK_FRACTION)
``.pcd.bin``    point count, a BEV histogram (8 x 8 cells  same count; moved points (lower
                of 17.5 m) and per-column sums             bound) <= FRACTION
``lidarseg``    point count and label histogram            relabelled points <= FRACTION
``labels2d``    per camera: valid-pixel count, class       changed pixels <= FRACTION
                histogram, depth sum
``.jpg``        a 16 x 9 area-averaged thumbnail           thumbnail PSNR >= 40 dB
other           nothing (sha256 only)                      byte-identical
==============  ========================================  =================================

A sketch can only bound a difference from below (two different grids can share a
histogram and index sums); what it catches is what goes wrong in practice: a wrong shape
or dtype, a missing or extra row, another class, a swapped axis (the index sums move), a
wrong or shifted image. A difference of a few voxels, points or pixels, as a last-bit
flip of a ray-casting decision makes, passes.
"""

from __future__ import annotations

import hashlib
import json
import math
import os

import numpy as np

from .table_precision import round_significant

__all__ = ["FRACTION", "MASK_FRACTION", "MIN_THUMB_PSNR", "ROW_BLOCK", "kind_of", "sketch_file", "compare_sketch"]

FRACTION = 1e-3          # the share of voxels / points / pixels allowed to differ
# Visibility masks get more room: one object voxel that flips at the object's boundary
# hides (or uncovers) a whole wedge of voxels behind it. Seen under the one-ulp
# perturbation test: 45 flipped semantics voxels (7e-5) hid 763 mask voxels (1.2e-3).
MASK_FRACTION = 5e-3
MIN_THUMB_PSNR = 40.0    # dB, between the 16 x 9 thumbnails of two images
ROW_BLOCK = 16           # table rows per hash
THUMB_HW = (9, 16)
_BEV_CELLS, _BEV_RANGE = 8, 70.0


def kind_of(relpath: str) -> str:
    """The sketch kind of a data-set file, from its path."""
    if relpath.endswith(".json"):
        return "table"
    if relpath.startswith("gts/") and relpath.endswith("labels.npz"):
        return "occ3d"
    if relpath.startswith("labels2d/") and relpath.endswith(".npz"):
        return "labels2d"
    if relpath.endswith("_lidarseg.bin"):
        return "lidarseg"
    if relpath.endswith(".pcd.bin"):
        return "lidar"
    if relpath.endswith(".jpg"):
        return "image"
    return "bytes"


# --- tables -------------------------------------------------------------------------

def _round(obj, digits: int):
    if isinstance(obj, float):
        return round_significant(obj, digits)
    if isinstance(obj, list):
        return [_round(v, digits) for v in obj]
    if isinstance(obj, dict):
        return {k: _round(v, digits) for k, v in obj.items()}
    return obj


def table_rows(obj, prefix=(), depth=0) -> list:
    """(path, value) rows of a JSON document: the elements of a top-level list, or the
    leaves of nested dicts down to depth 3 (annotations.json's scene -> sample -> info)."""
    if isinstance(obj, list) and depth == 0:
        return [((i,), v) for i, v in enumerate(obj)]
    if isinstance(obj, dict) and depth < 3:
        out = []
        for k in obj:
            v = obj[k]
            if isinstance(v, dict):
                out += table_rows(v, prefix + (k,), depth + 1)
            else:
                out.append((prefix + (k,), v))
        return out
    return [(prefix, obj)]


def _block_hashes(rows: list, digits: int) -> np.ndarray:
    out = np.zeros((len(rows) + ROW_BLOCK - 1) // ROW_BLOCK, np.uint32)
    for b in range(len(out)):
        chunk = [[list(p), _round(v, digits)] for p, v in rows[b * ROW_BLOCK:(b + 1) * ROW_BLOCK]]
        text = json.dumps(chunk, sort_keys=True, separators=(",", ":"))
        out[b] = int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little")
    return out


def _sketch_table(path: str) -> dict:
    with open(path, "rb") as f:
        try:
            doc = json.loads(f.read())
        except ValueError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from None
    rows = table_rows(doc)
    return {"rows": np.array(len(rows), np.int64), "h8": _block_hashes(rows, 8),
            "h6": _block_hashes(rows, 6)}


def _compare_table(ref: dict, new: dict, path: str, root: str) -> tuple[list, dict]:
    if int(ref["rows"]) != int(new["rows"]):
        return [f"{path}: {int(new['rows'])} rows, expected {int(ref['rows'])}"], {}
    bad6 = np.flatnonzero(ref["h6"] != new["h6"])
    flips = int(np.count_nonzero(ref["h8"] != new["h8"]))
    if len(bad6):
        b = int(bad6[0])
        lo, hi = b * ROW_BLOCK, min((b + 1) * ROW_BLOCK, int(ref["rows"])) - 1
        with open(os.path.join(root, path), "rb") as f:
            first = table_rows(json.loads(f.read()))[lo]
        return [f"{path}: rows {lo}-{hi} differ beyond 6 significant digits "
                f"({len(bad6)} block(s) of {ROW_BLOCK} rows; the first row is now "
                f"{json.dumps(first[1])[:160]})"], {}
    return [], {"row_blocks_last_digit": flips}


# --- Occ3D grids, point clouds, labels -----------------------------------------------

def _pad(a: np.ndarray, n: int, axis: int = -1) -> np.ndarray:
    """``a`` zero-padded along ``axis`` to length n (histograms of files with extra values)."""
    if a.shape[axis] >= n:
        return a
    width = [(0, 0)] * a.ndim
    width[axis] = (0, n - a.shape[axis])
    return np.pad(a, width)


def _hist_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = max(a.shape[-1], b.shape[-1])
    return np.abs(_pad(a, n) - _pad(b, n))


def _value_sketch(arr: np.ndarray, num_values: int) -> dict:
    """Histogram of the values and, per value, the sums of each axis index."""
    flat = arr.reshape(-1).astype(np.int64)
    hist = np.bincount(flat, minlength=num_values)
    idx = np.indices(arr.shape).reshape(arr.ndim, -1)
    moments = np.stack([np.bincount(flat, weights=i, minlength=num_values) for i in idx])
    return {"shape": np.array(arr.shape, np.int64), "hist": hist.astype(np.int64),
            "moments": moments.astype(np.int64)}


def _changed_lower_bound(ref: dict, new: dict) -> float:
    """Fewest elements that must have changed value to turn one sketch into the other.

    Changing m elements moves at most 2m counts between histogram bins, and each axis's
    index sums by at most 2m (size - 1) in all; the bound is the largest that any of
    these allows."""
    bound = _hist_diff(ref["hist"], new["hist"]).sum() / 2
    for axis, size in enumerate(ref["shape"]):
        if size > 1:
            bound = max(bound, _hist_diff(ref["moments"][axis], new["moments"][axis]).sum() / (2 * (size - 1)))
    return float(bound)


def _sketch_occ3d(path: str) -> dict:
    from .occ3d import read_labels_npz
    lab = read_labels_npz(path)
    out = {}
    for name, num in (("semantics", 18), ("mask_lidar", 2), ("mask_camera", 2)):
        for k, v in _value_sketch(getattr(lab, name), num).items():
            out[f"{name}.{k}"] = v
    return out


def _compare_grids(ref: dict, new: dict, path: str, limits: dict) -> tuple[list, dict]:
    worst = {}
    for name, limit in limits.items():
        r = {k: ref[f"{name}.{k}"] for k in ("shape", "hist", "moments")}
        n = {k: new[f"{name}.{k}"] for k in ("shape", "hist", "moments")}
        if not np.array_equal(r["shape"], n["shape"]):
            return [f"{path}: {name} has shape {tuple(n['shape'])}, expected {tuple(r['shape'])}"], {}
        total = int(np.prod(r["shape"]))
        changed = _changed_lower_bound(r, n)
        if changed > max(limit * total, 1.0):
            classes = np.flatnonzero(_hist_diff(r["hist"], n["hist"]))[:6].tolist()
            return [f"{path}: {name} differs in at least {changed:.0f} of {total} elements "
                    f"(> {limit:g}); values whose counts changed: {classes}"], {}
        key = "fraction_changed_lower_bound" if name == "semantics" else "mask_fraction_changed_lower_bound"
        worst[key] = max(worst.get(key, 0.0), changed / total)
    return [], worst


def _sketch_lidar(path: str) -> dict:
    from .pointcloud import read_lidar_bin
    pts = read_lidar_bin(path).astype(np.float64)
    edges = np.linspace(-_BEV_RANGE, _BEV_RANGE, _BEV_CELLS + 1)
    hist, _, _ = np.histogram2d(np.clip(pts[:, 0], -_BEV_RANGE, _BEV_RANGE),
                                np.clip(pts[:, 1], -_BEV_RANGE, _BEV_RANGE), bins=(edges, edges))
    return {"points": np.array(len(pts), np.int64), "bev": hist.astype(np.int64),
            "sums": pts.sum(axis=0)}


def _compare_lidar(ref: dict, new: dict, path: str) -> tuple[list, dict]:
    n = int(ref["points"])
    if int(new["points"]) != n:
        return [f"{path}: {int(new['points'])} points, expected {n}"], {}
    # one moved point shifts x, y, z by at most 2 * range, intensity by 255, ring by 64
    per_point = np.array([2 * _BEV_RANGE] * 3 + [255.0, 64.0])
    moved = max(np.abs(ref["bev"] - new["bev"]).sum() / 2,
                float(np.max(np.abs(ref["sums"] - new["sums"]) / per_point)))
    if moved > max(FRACTION * n, 1.0):
        return [f"{path}: at least {moved:.0f} of {n} points moved (> {FRACTION:g})"], {}
    return [], {"fraction_changed_lower_bound": moved / max(n, 1)}


def _sketch_lidarseg(path: str) -> dict:
    labels = np.fromfile(path, dtype=np.uint8)
    return {"points": np.array(len(labels), np.int64), "hist": np.bincount(labels, minlength=32)}


def _compare_lidarseg(ref: dict, new: dict, path: str) -> tuple[list, dict]:
    n = int(ref["points"])
    if int(new["points"]) != n:
        return [f"{path}: {int(new['points'])} labels, expected {n}"], {}
    changed = _hist_diff(ref["hist"], new["hist"]).sum() / 2
    if changed > max(FRACTION * n, 1.0):
        classes = np.flatnonzero(_hist_diff(ref["hist"], new["hist"]))[:6].tolist()
        return [f"{path}: at least {changed:.0f} of {n} points relabelled (> {FRACTION:g}); "
                f"classes whose counts changed: {classes}"], {}
    return [], {"fraction_changed_lower_bound": changed / max(n, 1)}


def _sketch_labels2d(path: str) -> dict:
    with np.load(path, allow_pickle=False) as z:
        depth, sem = z["depth"], z["semantics"]
    valid = depth > 0
    hist = [np.bincount(sem[v][valid[v]], minlength=18) for v in range(len(sem))]
    hist = np.stack([_pad(h, max(len(x) for x in hist)) for h in hist])
    return {"shape": np.array(depth.shape, np.int64), "valid": valid.reshape(len(sem), -1).sum(1),
            "hist": hist.astype(np.int64),
            "depth_sum": np.where(valid, depth, 0).astype(np.float64).reshape(len(sem), -1).sum(1)}


def _compare_labels2d(ref: dict, new: dict, path: str) -> tuple[list, dict]:
    if not np.array_equal(ref["shape"], new["shape"]):
        return [f"{path}: shape {tuple(new['shape'])}, expected {tuple(ref['shape'])}"], {}
    pixels = int(np.prod(ref["shape"][1:]))
    changed = _hist_diff(ref["hist"], new["hist"]).sum(1) / 2 + np.abs(ref["valid"] - new["valid"])
    # a changed pixel moves the depth sum by at most the LiDAR range
    changed = np.maximum(changed, np.abs(ref["depth_sum"] - new["depth_sum"]) / _BEV_RANGE)
    cam = int(np.argmax(changed))
    if changed[cam] > max(FRACTION * pixels, 1.0):
        return [f"{path}: camera {cam} differs in at least {changed[cam]:.0f} of {pixels} "
                f"pixels (> {FRACTION:g})"], {}
    return [], {"fraction_changed_lower_bound": float(changed.max()) / pixels}


# --- images ---------------------------------------------------------------------------

def _sketch_image(path: str) -> dict:
    import cv2
    img = cv2.imdecode(np.fromfile(path, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"{path}: not a decodable image")
    thumb = cv2.resize(img.astype(np.float32), (THUMB_HW[1], THUMB_HW[0]), interpolation=cv2.INTER_AREA)
    return {"shape": np.array(img.shape, np.int64), "thumb": np.round(thumb).astype(np.uint8)}


def thumb_psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR (dB) of two uint8 thumbnails; inf when equal."""
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return math.inf if mse == 0 else 10.0 * math.log10(255.0 ** 2 / mse)


def _compare_image(ref: dict, new: dict, path: str) -> tuple[list, dict]:
    if not np.array_equal(ref["shape"], new["shape"]):
        return [f"{path}: image of shape {tuple(new['shape'])}, expected {tuple(ref['shape'])}"], {}
    psnr = thumb_psnr(ref["thumb"], new["thumb"])
    if psnr < MIN_THUMB_PSNR:
        return [f"{path}: thumbnail PSNR {psnr:.1f} dB < {MIN_THUMB_PSNR:g} dB"], {}
    return [], {"thumb_psnr_db": psnr}


_SKETCH = {"table": _sketch_table, "occ3d": _sketch_occ3d, "lidar": _sketch_lidar,
           "lidarseg": _sketch_lidarseg, "labels2d": _sketch_labels2d, "image": _sketch_image}


def sketch_file(root: str, relpath: str) -> dict:
    """{field: array} of one file ({} for the kinds checked by bytes only)."""
    fn = _SKETCH.get(kind_of(relpath))
    return fn(os.path.join(root, relpath)) if fn else {}


def compare_sketch(ref: dict, new: dict, relpath: str, root: str) -> tuple[list, dict]:
    """(problems, stats) for one file whose bytes differ; no problems = the same data."""
    kind = kind_of(relpath)
    if kind == "bytes":
        return [f"{relpath}: bytes differ (this kind of file must be byte-identical)"], {}
    if set(ref) != set(new):
        return [f"{relpath}: sketch fields {sorted(new)} != {sorted(ref)}"], {}
    if kind == "table":
        return _compare_table(ref, new, relpath, root)
    if kind == "occ3d":
        return _compare_grids(ref, new, relpath, {"semantics": FRACTION, "mask_lidar": MASK_FRACTION,
                                                  "mask_camera": MASK_FRACTION})
    if kind == "lidar":
        return _compare_lidar(ref, new, relpath)
    if kind == "lidarseg":
        return _compare_lidarseg(ref, new, relpath)
    if kind == "labels2d":
        return _compare_labels2d(ref, new, relpath)
    return _compare_image(ref, new, relpath)
