"""Export and check reference outputs (DESIGN.md §8); ``compare.py`` compares a port.

Layout::

    tiny_data/reference/v<N>/<case>.npz     every array of one case (float64)
    tiny_data/reference/v<N>/manifest.json  versions, seeds, shapes, dtypes, sha256, tolerances

* ``export`` recomputes every registered case and writes a version folder atomically
  (a temporary folder, then rename). Only export writes these files.
* ``check`` recomputes every case and compares it with the stored arrays using the
  tolerances recorded in the manifest; this is part of the test suite.

Version 2 is the key scheme of ``registry.py`` (input / param / cotangent / numbered
intermediates / output / grad.input / grad.param). Version 1 used an older scheme
(parameters under ``input.`` and gradients under ``grad.<name>``); it is retired: its
files stay in the repository so that ports written against it can still be compared
(``rwref reference compare --version 1``), but rwref no longer computes it, so ``check``
refuses it.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from .registry import KEY_KINDS, all_cases, key_kind

__all__ = ["SCHEMA_VERSION", "CURRENT_VERSION", "RETIRED_VERSIONS", "default_root", "export",
           "check", "load_case", "load_manifest", "key_order", "sha256_of",
           "ReferenceInputError"]

SCHEMA_VERSION = 1     # the manifest's own layout
CURRENT_VERSION = 2    # bump when any stored value or key changes (a new case does not)
RETIRED_VERSIONS = {1: "reference v1 used the old key scheme (parameters as input.*, gradients "
                       "as grad.<name>); rwref computes v2 now. Its files stay readable by "
                       "`rwref reference compare --version 1`; check v2 instead."}


class ReferenceInputError(ValueError):
    """A file or argument the reference commands cannot use (exit status 2, not 1)."""


def default_root() -> Path:
    """``tiny_data/reference`` of the source checkout (next to the package)."""
    return Path(__file__).resolve().parents[2] / "tiny_data" / "reference"


def sha256_of(arr: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(arr).tobytes()).hexdigest()


def key_order(key: str) -> tuple:
    """Pipeline order: kind (input .. trajectory), then the intermediate's number, then name."""
    try:
        kind = key_kind(key)
    except ValueError:
        return (len(KEY_KINDS), 0, key)
    number = 0
    if kind == "intermediate":
        head = key.split(".")[1]
        number = int(head) if head.isdigit() else 0
    return (KEY_KINDS.index(kind), number, key)


def _entry(case, arrays: dict, version: int) -> dict:
    return {
        "eqs": list(case.eqs), "seed": case.seed, "description": case.description,
        "command": f"rwref reference export --version {version} --case {case.name}",
        "rtol": case.rtol, "atol": case.atol,
        "extra_tolerances": {k: list(v) for k, v in case.extra_tolerances.items()},
        "float32_tolerances": {k: list(v) for k, v in case.float32.items()},
        "arrays": {k: {"shape": list(v.shape), "dtype": str(v.dtype), "sha256": sha256_of(v)}
                   for k, v in sorted(arrays.items(), key=lambda kv: key_order(kv[0]))},
    }


def export(root: Path | None = None, version: int = CURRENT_VERSION, only: list[str] | None = None,
           command: str | None = None) -> Path:
    """Recompute the cases and write ``root/v<version>/`` atomically. Returns the folder."""
    import numba
    from .. import __version__

    if version in RETIRED_VERSIONS:
        raise ReferenceInputError(RETIRED_VERSIONS[version])
    root = Path(root) if root else default_root()
    cases = all_cases()
    if only:
        missing = sorted(set(only) - set(cases))
        if missing:
            raise ReferenceInputError(f"unknown reference case(s) {missing}; known: {sorted(cases)}")
        cases = {k: cases[k] for k in only}
    final = root / f"v{version}"
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".v{version}.", dir=root))
    manifest = {"schema_version": SCHEMA_VERSION, "reference_version": version,
                "key_scheme": "v2: input param cotangent intermediate.<NN> output grad.input "
                              "grad.param trajectory",
                "rwref_version": __version__, "numpy_version": np.__version__,
                "numba_version": numba.__version__,
                # the command that rebuilds the whole folder, whatever was exported last
                "command": command or f"rwref reference export --version {version}",
                "cases": {}}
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
            manifest["cases"][name] = _entry(case, arrays, version)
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
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ReferenceInputError(f"{path}: broken JSON ({e})") from None
    for field in ("schema_version", "cases"):
        if field not in manifest:
            raise ReferenceInputError(f"{path}: manifest lacks '{field}'")
    if manifest["schema_version"] != SCHEMA_VERSION:
        raise ReferenceInputError(f"{path}: schema {manifest['schema_version']}, this rwref reads "
                                  f"{SCHEMA_VERSION}")
    return manifest


def load_case(path: Path) -> dict:
    """Every array of a ``.npz`` of plain numeric arrays, or ReferenceInputError saying why not."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"reference file not found: {path}")
    with open(path, "rb") as f:
        head = f.read(6)
    if head == b"\x93NUMPY":
        raise ReferenceInputError(f"{path}: is a single .npy array; save one key per tensor "
                                  f"with np.savez(path, **{{'output.y': y, ...}})")
    if not head.startswith(b"PK"):      # every .npz is a zip archive
        raise ReferenceInputError(f"{path}: not a readable .npz (no zip signature; "
                                  f"{'empty file' if not head else 'first bytes ' + repr(head)})")
    try:
        loaded = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        if "allow_pickle" in str(e):
            raise ReferenceInputError(f"{path}: holds pickled Python objects; save plain "
                                      f"arrays with np.savez") from None
        raise ReferenceInputError(f"{path}: not a readable .npz ({type(e).__name__}: {e})") from None
    if isinstance(loaded, np.ndarray):
        raise ReferenceInputError(f"{path}: is a single .npy array; save one key per tensor "
                                  f"with np.savez(path, **{{'output.y': y, ...}})")
    try:
        with loaded as z:
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError, KeyError) as e:
        msg = "holds pickled Python objects" if "allow_pickle" in str(e) else \
            f"is truncated or corrupt ({type(e).__name__}: {e})"
        raise ReferenceInputError(f"{path}: {msg}") from None
    for key, arr in arrays.items():
        if arr.dtype.kind not in "biuf":
            raise ReferenceInputError(f"{path}: array {key!r} has dtype {arr.dtype}; reference "
                                      f"tensors are real numbers (float, int or bool)")
    return arrays


def check(root: Path | None = None, version: int = CURRENT_VERSION, only: list[str] | None = None,
          out=sys.stdout) -> bool:
    """Recompute every stored case and compare with the files. True iff all match."""
    from .compare import case_diffs

    if version in RETIRED_VERSIONS:
        raise ReferenceInputError(RETIRED_VERSIONS[version])
    folder = (Path(root) if root else default_root()) / f"v{version}"
    manifest = load_manifest(folder)
    cases = all_cases()
    names = only or list(manifest["cases"])
    ok_all = True
    for name in names:
        if name not in manifest["cases"]:
            raise ReferenceInputError(f"case {name!r} is not in {folder / 'manifest.json'}")
        if name not in cases:
            print(f"FAIL {name}: stored but no longer registered in rwref", file=out)
            ok_all = False
            continue
        entry = manifest["cases"][name]
        stored = load_case(folder / f"{name}.npz")
        for key, meta in entry["arrays"].items():
            if key not in stored or sha256_of(stored[key]) != meta["sha256"]:
                raise ReferenceInputError(f"{folder / (name + '.npz')}: array {key} does not "
                                          "match the manifest's sha256 (file edited or corrupt)")
        fresh = cases[name].run()
        diffs = case_diffs(stored, fresh, cases[name].tolerance_for)
        missing = sorted(set(stored) - set(fresh))
        case_ok = all(d.ok for d in diffs) and not missing and set(fresh) == set(stored)
        ok_all &= case_ok
        print(f"{'ok  ' if case_ok else 'FAIL'} {name} ({len(stored)} arrays)", file=out)
        for d in diffs:
            if not d.ok:
                print("     " + d.line(), file=out)
        for key in sorted(set(fresh) ^ set(stored)):
            where = "computed but not stored" if key in fresh else "stored but not computed"
            print(f"     FAIL {key}: {where}", file=out)
    unregistered = sorted(set(cases) - set(manifest["cases"]))
    if unregistered and not only:
        print(f"note: registered but not exported yet: {unregistered} "
              "(run `rwref reference export`)", file=out)
    return ok_all
