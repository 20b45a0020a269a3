"""Export, check and compare reference outputs (DESIGN.md §8).

Layout::

    tiny_data/reference/v<N>/<case>.npz     every array of one case (float64)
    tiny_data/reference/v<N>/manifest.json  versions, seeds, shapes, dtypes, sha256, tolerances

* ``export`` recomputes every registered case and writes a new version folder
  atomically (a temporary folder, then rename). Only export writes these files.
* ``check`` recomputes every case and compares it with the stored arrays using
  the tolerances recorded in the manifest; this is part of the test suite.
* ``compare`` compares a foreign implementation's ``.npz`` (the same keys as one
  of our cases) with ours: per-tensor max abs / rel error and the first mismatch
  in the order inputs -> intermediates -> outputs -> gradients, so the first
  divergent tensor is the one to debug.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .registry import KEY_PREFIXES, all_cases

__all__ = ["SCHEMA_VERSION", "CURRENT_VERSION", "default_root", "export", "check", "compare",
           "TensorDiff", "diff_arrays", "load_case", "load_manifest"]

SCHEMA_VERSION = 1
CURRENT_VERSION = 1   # bump when any stored value changes (a new case does not change values)


def default_root() -> Path:
    """``tiny_data/reference`` of the source checkout (next to the package)."""
    return Path(__file__).resolve().parents[2] / "tiny_data" / "reference"


def _sha256(arr: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(arr).tobytes()).hexdigest()


def _key_order(key: str) -> tuple:
    prefix = key.split(".", 1)[0]
    return (KEY_PREFIXES.index(prefix) if prefix in KEY_PREFIXES else len(KEY_PREFIXES), key)


def export(root: Path | None = None, version: int = CURRENT_VERSION, only: list[str] | None = None,
           command: str = "rwref reference export") -> Path:
    """Recompute the cases and write ``root/v<version>/`` atomically. Returns the folder."""
    import numba
    from rwref import __version__

    root = Path(root) if root else default_root()
    cases = all_cases()
    if only:
        missing = sorted(set(only) - set(cases))
        if missing:
            raise ValueError(f"unknown reference case(s) {missing}; known: {sorted(cases)}")
        cases = {k: cases[k] for k in only}
    final = root / f"v{version}"
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".v{version}.", dir=root))
    manifest = {"schema_version": SCHEMA_VERSION, "reference_version": version,
                "rwref_version": __version__, "numpy_version": np.__version__,
                "numba_version": numba.__version__, "command": command, "cases": {}}
    try:
        if only and final.exists():  # keep the cases not recomputed
            old = load_manifest(final)
            for name, entry in old["cases"].items():
                if name not in cases:
                    shutil.copy2(final / f"{name}.npz", tmp / f"{name}.npz")
                    manifest["cases"][name] = entry
        for name, case in cases.items():
            arrays = case.run()
            with open(tmp / f"{name}.npz", "wb") as f:
                np.savez(f, **arrays)
            manifest["cases"][name] = {
                "eqs": list(case.eqs), "seed": case.seed, "description": case.description,
                "rtol": case.rtol, "atol": case.atol,
                "extra_tolerances": {k: list(v) for k, v in case.extra_tolerances.items()},
                "arrays": {k: {"shape": list(v.shape), "dtype": str(v.dtype), "sha256": _sha256(v)}
                           for k, v in sorted(arrays.items(), key=lambda kv: _key_order(kv[0]))},
            }
        manifest["cases"] = dict(sorted(manifest["cases"].items()))
        with open(tmp / "manifest.json", "w") as f:
            json.dump(manifest, f, indent=1)
            f.write("\n")
        if final.exists():
            old_dir = Path(tempfile.mkdtemp(prefix=f".old-v{version}.", dir=root))
            os.replace(final, old_dir / "v")
            os.replace(tmp, final)
            shutil.rmtree(old_dir)
        else:
            os.replace(tmp, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return final


def load_manifest(folder: Path) -> dict:
    path = Path(folder) / "manifest.json"
    if not path.exists():
        raise FileNotFoundError(f"no reference manifest at {path}; run `rwref reference export`")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: broken JSON ({e})") from None
    for field in ("schema_version", "cases"):
        if field not in manifest:
            raise ValueError(f"{path}: manifest lacks '{field}'")
    if manifest["schema_version"] != SCHEMA_VERSION:
        raise ValueError(f"{path}: schema {manifest['schema_version']}, this rwref reads "
                         f"{SCHEMA_VERSION}")
    return manifest


def load_case(path: Path) -> dict:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"reference file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError) as e:
        raise ValueError(f"{path}: not a readable .npz ({e})") from None


@dataclass
class TensorDiff:
    key: str
    shape_ok: bool
    max_abs: float
    max_rel: float
    worst_index: tuple
    ours: float
    theirs: float
    ok: bool
    note: str = ""

    def line(self) -> str:
        status = "ok  " if self.ok else "FAIL"
        if not self.shape_ok:
            return f"{status} {self.key:<36} {self.note}"
        return (f"{status} {self.key:<36} max_abs={self.max_abs:.3e} max_rel={self.max_rel:.3e}"
                f" worst={self.worst_index} ours={self.ours:.10g} theirs={self.theirs:.10g}")


def diff_arrays(key: str, ours: np.ndarray, theirs: np.ndarray, rtol: float, atol: float) -> TensorDiff:
    """Per-tensor error: pass iff |ours - theirs| <= atol + rtol |ours| everywhere."""
    if ours.shape != theirs.shape:
        return TensorDiff(key, False, np.inf, np.inf, (), np.nan, np.nan, False,
                          f"shape {theirs.shape} != expected {ours.shape}")
    a = np.asarray(ours, dtype=np.float64)
    b = np.asarray(theirs, dtype=np.float64)
    if a.size == 0:
        return TensorDiff(key, True, 0.0, 0.0, (), 0.0, 0.0, True)
    nan_mismatch = np.isnan(a) != np.isnan(b)
    err = np.where(np.isnan(a) & np.isnan(b), 0.0, np.abs(a - b))
    err = np.where(nan_mismatch, np.inf, err)
    rel = err / np.maximum(np.abs(a), 1e-300)
    bad = err > atol + rtol * np.abs(a)
    score = np.where(bad, err / (atol + rtol * np.abs(a)), 0.0) if bad.any() else err
    worst = tuple(int(i) for i in np.unravel_index(int(np.argmax(score)), a.shape))
    return TensorDiff(key, True, float(err.max()), float(rel.max()), worst, float(a[worst]),
                      float(b[worst]), not bool(bad.any()))


def _case_diffs(ours: dict, theirs: dict, rtol_atol_for) -> list[TensorDiff]:
    diffs = []
    for key in sorted(ours, key=_key_order):
        if key not in theirs:
            diffs.append(TensorDiff(key, False, np.inf, np.inf, (), np.nan, np.nan, False, "missing"))
            continue
        rtol, atol = rtol_atol_for(key)
        diffs.append(diff_arrays(key, ours[key], theirs[key], rtol, atol))
    for key in sorted(set(theirs) - set(ours)):
        diffs.append(TensorDiff(key, False, 0, 0, (), np.nan, np.nan, True, "extra key (ignored)"))
    return diffs


def check(root: Path | None = None, version: int = CURRENT_VERSION, only: list[str] | None = None,
          out=sys.stdout) -> bool:
    """Recompute every stored case and compare with the files. True iff all match."""
    folder = (Path(root) if root else default_root()) / f"v{version}"
    manifest = load_manifest(folder)
    cases = all_cases()
    names = only or list(manifest["cases"])
    ok_all = True
    for name in names:
        if name not in manifest["cases"]:
            raise ValueError(f"case {name!r} is not in {folder / 'manifest.json'}")
        if name not in cases:
            print(f"FAIL {name}: stored but no longer registered in rwref", file=out)
            ok_all = False
            continue
        entry = manifest["cases"][name]
        stored = load_case(folder / f"{name}.npz")
        for key, meta in entry["arrays"].items():
            if key not in stored or _sha256(stored[key]) != meta["sha256"]:
                raise ValueError(f"{folder / (name + '.npz')}: array {key} does not match the "
                                 "manifest's sha256 (file edited or corrupt)")
        extra = {k: tuple(v) for k, v in entry.get("extra_tolerances", {}).items()}

        def tol_for(key, entry=entry, extra=extra):
            return extra.get(key.split(".", 1)[0], (entry["rtol"], entry["atol"]))

        fresh = cases[name].run()
        diffs = _case_diffs(stored, fresh, tol_for)
        case_ok = all(d.ok for d in diffs)
        ok_all &= case_ok
        print(f"{'ok  ' if case_ok else 'FAIL'} {name} ({len(stored)} arrays)", file=out)
        for d in diffs:
            if not d.ok:
                print("     " + d.line(), file=out)
    unregistered = sorted(set(cases) - set(manifest["cases"]))
    if unregistered and not only:
        print(f"note: registered but not exported yet: {unregistered} "
              "(run `rwref reference export`)", file=out)
    return ok_all


def compare(theirs_path: Path, case: str | None = None, root: Path | None = None,
            version: int = CURRENT_VERSION, rtol: float | None = None, atol: float | None = None,
            out=sys.stdout) -> bool:
    """Compare a foreign ``.npz`` with our stored case. True iff every tensor matches.

    The case is ``case`` or, by default, the stem of the file name (``conv2d.npz``).
    Tolerances default to the case's own (float64); pass looser ``rtol``/``atol``
    for a float32 implementation.
    """
    theirs_path = Path(theirs_path)
    folder = (Path(root) if root else default_root()) / f"v{version}"
    manifest = load_manifest(folder)
    name = case or theirs_path.stem
    if name not in manifest["cases"]:
        raise ValueError(f"no reference case {name!r} (known: {sorted(manifest['cases'])}); "
                         "pass --case")
    entry = manifest["cases"][name]
    ours = load_case(folder / f"{name}.npz")
    theirs = load_case(theirs_path)

    def tol_for(key):
        base = tuple(entry.get("extra_tolerances", {}).get(key.split(".", 1)[0],
                                                            (entry["rtol"], entry["atol"])))
        return (rtol if rtol is not None else base[0], atol if atol is not None else base[1])

    diffs = _case_diffs(ours, theirs, tol_for)
    print(f"comparing {theirs_path} with reference case {name} (v{version})", file=out)
    for d in diffs:
        print("  " + d.line(), file=out)
    first_bad = next((d for d in diffs if not d.ok), None)
    if first_bad is not None:
        print(f"FIRST MISMATCH: {first_bad.key} — debug this tensor first", file=out)
        return False
    print("all tensors match", file=out)
    return True
