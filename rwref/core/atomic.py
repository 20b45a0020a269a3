"""Atomic file writes: write to a temporary file in the same folder, then rename.

A reader (or a crash) never sees a half-written file: ``os.replace`` is atomic on
POSIX when source and destination are on one file system.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile

import numpy as np

__all__ = ["atomic_path", "atomic_savez", "atomic_write_text", "atomic_write_json", "is_inside",
           "check_replaceable_dir"]


@contextlib.contextmanager
def atomic_path(path, suffix: str = ""):
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=suffix + ".tmp",
                               dir=folder)
    os.close(fd)
    # mkstemp makes the file 0600; give it the permissions a plain open() would.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def atomic_savez(path, compressed: bool = True, **arrays) -> None:
    """``np.savez[_compressed]`` to ``path`` atomically (no pickled objects allowed)."""
    for k, v in arrays.items():
        if np.asarray(v).dtype == object:
            raise TypeError(f"atomic_savez: array '{k}' has dtype object; pickles are not allowed")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            (np.savez_compressed if compressed else np.savez)(f, **arrays)


def atomic_write_text(path, text: str) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "w") as f:
            f.write(text)


def _strict(obj):
    """Non-finite floats -> None, so that the file is strict JSON (a NaN or an
    Infinity token is not JSON; JavaScript's JSON.parse and many readers refuse it).
    A metric that is undefined (an IoU of a class absent from both prediction and
    ground truth) is then ``null``, as in ``rwref eval occ``'s files."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict(v) for v in obj]
    return obj


def atomic_write_json(path, obj) -> None:
    """Write ``obj`` as strict JSON (NaN and +-inf become null), atomically."""
    atomic_write_text(path, json.dumps(_strict(obj), indent=1, sort_keys=False,
                                       allow_nan=False) + "\n")


def is_inside(path, folder) -> bool:
    """True if ``path`` is ``folder`` or lies below it (symlinks resolved): the test every
    command that writes uses to keep its output out of its inputs."""
    path, folder = os.path.realpath(os.fspath(path)), os.path.realpath(os.fspath(folder))
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def check_replaceable_dir(out: str, given, manifest: str, what: str) -> None:
    """An output folder that is renamed into place replaces what is at ``out``: refuse
    anything but nothing, an empty folder, or an earlier output of the same kind (a folder
    holding ``manifest``). ``given`` is the path as the user wrote it, ``what`` names the
    kind of output ("a label set") for the message."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise ValueError(f"--out {given} exists and is not a folder")
    if os.path.isdir(out) and os.listdir(out) and not os.path.isfile(os.path.join(out, manifest)):
        raise ValueError(f"--out {given} is a non-empty folder that is not {what} "
                         f"(no {manifest}); refusing to replace it")
