"""Is a regenerated data set the published one? A strict and a portable answer.

The synthetic world is deterministic, but not to the last bit across CPUs: NumPy's
float64 math and OpenBLAS pick their code by CPU (AVX-512 or AVX2), and a last-bit
difference can reach the file bytes (a table digit, a JPEG, a float32 LiDAR
coordinate). So a data set is checked two ways against what ``tiny_data/checksums``
publishes for it:

* **strict**: every file's sha256 equals ``<name>.sha256``. It holds on the machine
  (CPU kind and library builds) that wrote the file, and is the test of determinism
  there.
* **portable**: every file whose bytes differ is compared through its sketch in
  ``<name>.digest.npz`` (``rwref/data/portable_sketch.py``): tables equal row by row
  at 6 significant digits (they are written at 8), Occ3D grids, LiDAR points, lidarseg
  labels and 2D labels equal but for at most ``FRACTION`` of their elements (visibility
  masks ``MASK_FRACTION``), images
  within a thumbnail PSNR of ``MIN_THUMB_PSNR``. Missing or extra files, other shapes,
  row counts or classes always fail.

``rwref data checksum DIR --check FILE.sha256`` runs the strict check and, when it
fails and a digest lies beside the checksum file, the portable one; it says which
held and by how much. The pipeline goes on when either holds.

The digest file is an ``.npz`` (no pickles): a JSON member ``meta`` (the file list
with each file's kind and sha256, the tolerances, and the machine that wrote it) and,
for each sketch field, the concatenated values of all files with their shapes.
"""

from __future__ import annotations

import json
import os
import platform
import zlib
from dataclasses import dataclass, field

import numpy as np

from .checksums import compare_checksums, dataset_checksums
from .portable_sketch import FRACTION, MASK_FRACTION, MIN_THUMB_PSNR, ROW_BLOCK, compare_sketch, kind_of, sketch_file

__all__ = ["DIGEST_FORMAT", "digest_path_for", "machine_signature", "build_digest", "write_digest",
           "read_digest", "verify_dataset", "VerifyReport"]

DIGEST_FORMAT = "rwref-data-digest"
_DIGEST_VERSION = 1


def digest_path_for(checksum_path) -> str:
    """``x/tiny_seed0.sha256`` -> ``x/tiny_seed0.digest.npz``."""
    path = os.fspath(checksum_path)
    stem = path[:-len(".sha256")] if path.endswith(".sha256") else path
    return stem + ".digest.npz"


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_signature() -> dict:
    """What decides the last bits of a generated file: CPU, NumPy's SIMD targets, builds."""
    import cv2
    import numba
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as feats
    except ImportError:  # NumPy 1.x
        from numpy.core._multiarray_umath import __cpu_features__ as feats
    simd = sorted(k for k, v in feats.items() if v and k.startswith(("AVX", "X86_V")))
    return {"cpu": _cpu_model(), "simd": simd, "numpy": np.__version__, "numba": numba.__version__,
            "opencv": cv2.__version__, "zlib": zlib.ZLIB_RUNTIME_VERSION}


def build_digest(root, sums: dict | None = None, progress=None) -> tuple[dict, dict]:
    """(meta, arrays) of the digest of the data set at ``root``."""
    root = os.fspath(root)
    sums = dataset_checksums(root) if sums is None else sums
    files, columns = {}, {}
    for relpath in sorted(sums):
        kind = kind_of(relpath)
        files[relpath] = {"kind": kind, "sha256": sums[relpath]}
        for name, arr in sketch_file(root, relpath).items():
            columns.setdefault(f"{kind}.{name}", []).append(np.asarray(arr))
        if progress:
            progress()
    arrays = {}
    for key, values in columns.items():
        arrays[key + ".data"] = np.concatenate([v.reshape(-1) for v in values])
        arrays[key + ".shape"] = np.array([v.shape for v in values], np.int64).reshape(len(values), -1)
    meta = {"format": DIGEST_FORMAT, "version": _DIGEST_VERSION, "files": files,
            "tolerances": {"fraction": FRACTION, "mask_fraction": MASK_FRACTION, "min_thumb_psnr_db": MIN_THUMB_PSNR,
                           "table_row_block": ROW_BLOCK, "table_digits_strict": 8,
                           "table_digits_portable": 6},
            "machine": machine_signature()}
    return meta, arrays


def write_digest(path, meta: dict, arrays: dict) -> None:
    from .npzio import savez_deterministic
    savez_deterministic(path, meta=np.array(json.dumps(meta, sort_keys=True)), **arrays)


@dataclass
class Digest:
    meta: dict
    sketches: dict      # relpath -> {field: array}


def read_digest(path) -> Digest:
    """Load a digest file; a clear error if it is missing or malformed."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"digest file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("meta").reshape(-1)[0]))   # stored as a 1-element array
    except (ValueError, KeyError, OSError) as e:
        raise ValueError(f"{path}: not a readable data digest ({e})") from None
    if meta.get("format") != DIGEST_FORMAT or meta.get("version") != _DIGEST_VERSION:
        raise ValueError(f"{path}: format {meta.get('format')!r} v{meta.get('version')}, "
                         f"expected {DIGEST_FORMAT!r} v{_DIGEST_VERSION}")
    by_kind: dict[str, list] = {}
    for relpath in sorted(meta["files"]):
        by_kind.setdefault(meta["files"][relpath]["kind"], []).append(relpath)
    sketches = {p: {} for p in meta["files"]}
    for key in sorted(k[:-len(".data")] for k in arrays if k.endswith(".data")):
        kind, name = key.split(".", 1)
        data, shapes = arrays[key + ".data"], arrays[key + ".shape"]
        paths = by_kind.get(kind, [])
        if len(shapes) != len(paths):
            raise ValueError(f"{path}: {key} has {len(shapes)} entries for {len(paths)} files")
        offset = 0
        for relpath, shape in zip(paths, shapes):
            n = int(np.prod(shape))
            sketches[relpath][name] = data[offset:offset + n].reshape(tuple(int(s) for s in shape))
            offset += n
    return Digest(meta, sketches)


@dataclass
class VerifyReport:
    """What the strict and the portable check found."""
    files: int
    strict_diffs: list                        # compare_checksums lines
    problems: list = field(default_factory=list)   # portable failures (empty: it held)
    differing: dict = field(default_factory=dict)  # kind -> number of files whose bytes differ
    worst: dict = field(default_factory=dict)      # stat name -> worst value over the files
    same_machine: bool | None = None               # this machine == the digest's writer
    portable_checked: bool = False

    @property
    def strict_ok(self) -> bool:
        return not self.strict_diffs

    @property
    def ok(self) -> bool:
        return self.strict_ok or (self.portable_checked and not self.problems)

    def lines(self) -> list:
        if self.strict_ok:
            return [f"strict: all {self.files} files are byte-identical to the published set"]
        out = [f"strict: {len(self.strict_diffs)} of {self.files} files differ in their bytes"]
        if not self.portable_checked:
            return out + ["portable: no digest to check against"]
        if self.same_machine is not None:
            out.append("the published set was written on " +
                       ("this machine kind and these library builds" if self.same_machine
                        else "another CPU or other library builds"))
        kinds = ", ".join(f"{n} {k}" for k, n in sorted(self.differing.items()))
        if self.problems:
            return out + [f"portable: FAILED ({len(self.problems)} file(s) differ beyond the "
                          f"tolerances)"] + ["  " + p for p in self.problems[:20]]
        stats = []
        if "row_blocks_last_digit" in self.worst:
            stats.append(f"{self.worst['row_blocks_last_digit']} table row block(s) differ "
                         f"only in the last (8th) digit")
        if "fraction_changed_lower_bound" in self.worst:
            stats.append(f"at most {100 * self.worst['fraction_changed_lower_bound']:.3f} % of "
                         f"any grid's / cloud's / label map's elements changed (limit "
                         f"{100 * FRACTION:g} %)")
        if "mask_fraction_changed_lower_bound" in self.worst:
            stats.append(f"at most {100 * self.worst['mask_fraction_changed_lower_bound']:.3f} % "
                         f"of any visibility mask's voxels changed (limit {100 * MASK_FRACTION:g} %)")
        if "thumb_psnr_db" in self.worst:
            stats.append(f"image thumbnails >= {self.worst['thumb_psnr_db']:.1f} dB PSNR "
                         f"(limit {MIN_THUMB_PSNR:g} dB)")
        return out + [f"portable: verified ({kinds} file(s) differ in bytes only within the "
                      f"tolerances)"] + ["  " + s for s in stats]


def verify_dataset(root, expected_sums: dict, digest: Digest | None) -> VerifyReport:
    """Check the data set at ``root`` strictly against ``expected_sums`` and, if that
    fails and a digest is given, portably against it."""
    root = os.fspath(root)
    actual = dataset_checksums(root)
    report = VerifyReport(files=len(expected_sums), strict_diffs=compare_checksums(expected_sums, actual))
    if report.strict_ok or digest is None:
        return report
    report.portable_checked = True
    report.same_machine = digest.meta.get("machine") == machine_signature()
    listed = digest.meta["files"]
    for relpath in sorted(set(listed) - set(actual)):
        report.problems.append(f"{relpath}: missing")
    for relpath in sorted(set(actual) - set(listed)):
        report.problems.append(f"{relpath}: not in the published set")
    for relpath in sorted(set(listed) & set(actual)):
        if listed[relpath]["sha256"] == actual[relpath]:
            continue
        kind = listed[relpath]["kind"]
        report.differing[kind] = report.differing.get(kind, 0) + 1
        try:
            new = sketch_file(root, relpath)
        except ValueError as e:
            report.problems.append(str(e))
            continue
        problems, stats = compare_sketch(digest.sketches[relpath], new, relpath, root)
        report.problems += problems
        for name, value in stats.items():
            if name == "thumb_psnr_db":
                report.worst[name] = min(report.worst.get(name, np.inf), value)
            elif name == "row_blocks_last_digit":
                report.worst[name] = report.worst.get(name, 0) + value
            else:
                report.worst[name] = max(report.worst.get(name, 0.0), value)
    return report
