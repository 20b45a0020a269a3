"""Checkpoints: parameters, optimiser state and metadata in one ``.npz`` (no pickle).

Layout of the file (an uncompressed numpy zip archive; every member is a plain
numeric array, so it loads with ``allow_pickle=False`` in any numpy):

    param.<name>          every parameter, e.g. ``param.enc.conv1.W``
    optim.<name>          every optimiser-state array, e.g. ``optim.adamw.m.enc.conv1.W``
    meta                  the metadata dict as UTF-8 JSON bytes, a uint8 array
    checkpoint_version    0-d int64, the layout version (currently 1)

Saving goes through ``rwref.core.atomic`` (temporary file beside the target,
then ``os.replace``): a crash or an error mid-write leaves the previous
checkpoint untouched and no temporary file behind. Loading reads everything
into memory, checks the zip CRCs (so truncation and bit flips are caught) and,
given ``expected_params`` (e.g. ``model.params``), checks names, shapes and
dtypes, with one error listing every problem.

Note: meta goes through JSON, so tuples come back as lists and dict keys as
strings. Keep it to str, int, float, bool, None, list and dict.
"""

from __future__ import annotations

import json
import os
import struct
import zipfile
import zlib

import numpy as np

from .atomic import atomic_savez

__all__ = ["save_checkpoint", "load_checkpoint", "CHECKPOINT_VERSION"]

CHECKPOINT_VERSION = 1
_PARAM, _OPTIM, _META, _VERSION = "param.", "optim.", "meta", "checkpoint_version"


def _as_plain_array(what: str, value) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype == object or arr.dtype.kind not in "biufc":
        raise TypeError(f"save_checkpoint: {what} has dtype {arr.dtype}; only numeric/bool arrays "
                        "can be stored without pickle")
    return arr


def save_checkpoint(path, params: dict, optimizer_state: dict | None = None,
                    meta: dict | None = None) -> None:
    """Write ``params`` (name -> array), optimiser state and ``meta`` to ``path`` atomically."""
    arrays = {}
    for name, value in params.items():
        arrays[_PARAM + name] = _as_plain_array(f"param '{name}'", value)
    for name, value in (optimizer_state or {}).items():
        arrays[_OPTIM + name] = _as_plain_array(f"optimiser state '{name}'", value)
    try:
        text = json.dumps({} if meta is None else meta, allow_nan=True)
    except TypeError as exc:
        raise TypeError(f"save_checkpoint: meta is not JSON-serialisable ({exc})") from None
    arrays[_META] = np.frombuffer(text.encode("utf-8"), dtype=np.uint8)
    arrays[_VERSION] = np.array(CHECKPOINT_VERSION, dtype=np.int64)
    # Uncompressed: weights barely compress, and stored members keep loading fast.
    atomic_savez(path, compressed=False, **arrays)


def load_checkpoint(path, expected_params: dict | None = None):
    """Read a checkpoint. Returns ``(params, optim_state, meta)``.

    ``params`` maps name -> array (without the ``param.`` prefix), ``optim_state``
    maps name -> array (without ``optim.``; pass it to ``AdamW.load_state_dict``),
    ``meta`` is the dict given at save time ({} if none). With ``expected_params``
    (name -> array), the stored params must have exactly those names, shapes and
    dtypes; otherwise ``ValueError`` lists the missing, unexpected (possibly
    renamed) and mismatched keys.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"checkpoint {path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as archive:
            stored = {k: np.array(archive[k]) for k in archive.files}
    except PermissionError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, struct.error,
            zlib.error, UnicodeDecodeError) as exc:
        if "allow_pickle" in str(exc):
            # np.savez of a Python object pickles it; unpickling could run arbitrary code
            raise ValueError(f"checkpoint {path}: holds pickled Python objects (an object "
                             f"array), which rwref never loads; a checkpoint holds numeric "
                             f"arrays and a JSON 'meta' only") from exc
        raise ValueError(f"checkpoint {path}: the file is truncated or corrupt "
                         f"({type(exc).__name__}: {exc})") from exc

    version = stored.pop(_VERSION, None)
    if version is None or version.shape != () or int(version) != CHECKPOINT_VERSION:
        raise ValueError(f"checkpoint {path}: missing or unsupported '{_VERSION}' "
                         f"({version!r}); expected {CHECKPOINT_VERSION}")
    if _META not in stored:
        raise ValueError(f"checkpoint {path}: missing the '{_META}' entry")
    meta_bytes = stored.pop(_META)
    try:
        if meta_bytes.dtype != np.uint8 or meta_bytes.ndim != 1:
            raise ValueError(f"expected a 1-d uint8 array, got {meta_bytes.dtype} {meta_bytes.shape}")
        meta = json.loads(meta_bytes.tobytes().decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"checkpoint {path}: the '{_META}' entry is not valid JSON ({exc})") from exc

    params, optim_state, unknown = {}, {}, []
    for key, arr in stored.items():
        if key.startswith(_PARAM):
            params[key[len(_PARAM):]] = arr
        elif key.startswith(_OPTIM):
            optim_state[key[len(_OPTIM):]] = arr
        else:
            unknown.append(key)
    if unknown:
        raise ValueError(f"checkpoint {path}: unknown keys {sorted(unknown)} (expected "
                         f"'{_PARAM}*', '{_OPTIM}*', '{_META}', '{_VERSION}')")
    if expected_params is not None:
        _validate(path, params, expected_params)
    return params, optim_state, meta


def _validate(path: str, params: dict, expected: dict) -> None:
    missing = sorted(set(expected) - set(params))
    extra = sorted(set(params) - set(expected))
    problems = []
    for name in missing:
        want = np.asarray(expected[name])
        # A stored key with the same shape and dtype is a likely rename: say so.
        twins = [k for k in extra if params[k].shape == want.shape and params[k].dtype == want.dtype]
        hint = f" (renamed? the file has {', '.join(repr(_PARAM + k) for k in twins)} " \
               f"with the same shape)" if twins else ""
        problems.append(f"missing key '{_PARAM}{name}' shape {want.shape}{hint}")
    for name in extra:
        problems.append(f"unexpected key '{_PARAM}{name}' shape {params[name].shape}")
    for name in sorted(set(expected) & set(params)):
        want, got = np.asarray(expected[name]), params[name]
        if got.shape != want.shape:
            problems.append(f"'{_PARAM}{name}': shape {got.shape} in the file, expected {want.shape}")
        elif got.dtype != want.dtype:
            problems.append(f"'{_PARAM}{name}': dtype {got.dtype} in the file, expected {want.dtype}")
    if problems:
        raise ValueError(f"checkpoint {path} does not match the expected parameters:\n  "
                         + "\n  ".join(problems))
