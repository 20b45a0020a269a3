"""Byte-deterministic ``.npz`` files.

``np.savez_compressed`` stamps every member of the zip archive with the current
time, so writing the same arrays twice gives different bytes, and a checksum of a
generated data set would change on every run. This writer builds the same archive
(one ``<name>.npy`` member per array, deflate-compressed, readable by ``np.load``)
but with a fixed timestamp and the members in sorted order. No pickles.
"""

from __future__ import annotations

import io
import os
import zipfile

import numpy as np

from ..core.atomic import atomic_path

__all__ = ["savez_deterministic", "npz_bytes"]

_FIXED_DATE = (1980, 1, 1, 0, 0, 0)  # the earliest date a zip entry can hold


def npz_bytes(arrays: dict, compressed: bool = True) -> bytes:
    """The bytes of an npz archive holding ``arrays`` (name -> array)."""
    buf = io.BytesIO()
    method = zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, mode="w", compression=method) as zf:
        for name in sorted(arrays):
            arr = np.asarray(arrays[name])
            if arr.dtype == object:
                raise TypeError(f"npz: array '{name}' has dtype object; pickles are not allowed")
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(name + ".npy", date_time=_FIXED_DATE)
            info.compress_type = method
            info.external_attr = 0o600 << 16
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def savez_deterministic(path, compressed: bool = True, atomic: bool = True, **arrays) -> None:
    """Write ``arrays`` to ``path`` (atomically by default); same arrays -> same bytes."""
    data = npz_bytes(arrays, compressed)
    if atomic:
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                f.write(data)
    else:
        os.makedirs(os.path.dirname(os.path.abspath(os.fspath(path))), exist_ok=True)
        with open(path, "wb") as f:
            f.write(data)
