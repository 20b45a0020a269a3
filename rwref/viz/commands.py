"""meshcat viewer commands as plain dicts, and their msgpack wire format.

The meshcat viewer (``meshcat/viewer/src/index.js``, ``handle_command``) understands
messages ``{"type": "set_object" | "set_transform" | "set_property" | "set_animation"
| "delete", "path": "/a/b", ...}``. Python's meshcat builds them from classes and
sends them msgpack-encoded; here they are plain dicts so a reader sees exactly what
goes over the wire, and the same list of dicts feeds both the live server
(``server.py``) and the static page (``html_export.py``).

Numbers arrays: a numpy array inside a command is sent as a msgpack "ext" value whose
type code names a JavaScript typed array. The viewer's decoder (msgpack-lite) turns
code 0x17 into a ``Float32Array`` (the codes are msgpack-lite's; meshcat's
``geometry.py`` uses the same ones), so big arrays cost 4 bytes per number.
"""

from __future__ import annotations

import uuid

import numpy as np
import umsgpack

__all__ = ["set_object", "set_transform", "set_property", "set_animation", "delete",
           "pack_command", "unpack_command", "stable_uuid", "EXT_CODES"]

# numpy dtype -> msgpack-lite extension code of the matching JS typed array.
EXT_CODES = {np.dtype(np.uint8): 0x12, np.dtype(np.int32): 0x15,
             np.dtype(np.uint32): 0x16, np.dtype(np.float32): 0x17}
_DTYPE_OF_CODE = {code: dtype for dtype, code in EXT_CODES.items()}

# A fixed namespace: the same scene gives the same uuids, hence a byte-identical page.
_UUID_NAMESPACE = uuid.UUID("6f1d3c52-8f5e-4a44-9a55-2f8b1a7e0c11")


def stable_uuid(*parts) -> str:
    """A deterministic uuid string for a three.js object/geometry/material."""
    return str(uuid.uuid5(_UUID_NAMESPACE, "/".join(str(p) for p in parts)))


def _check_path(path: str) -> str:
    if not isinstance(path, str) or not path.startswith("/"):
        raise ValueError(f"path: expected a string starting with '/', got {path!r}")
    return path


def set_object(path: str, obj: dict) -> dict:
    """Replace the object at ``path`` with a three.js JSON object (ObjectLoader format)."""
    return {"type": "set_object", "path": _check_path(path), "object": obj}


def set_transform(path: str, matrix: np.ndarray) -> dict:
    """Set the 4x4 transform (row-major numpy) of the node at ``path``.

    three.js' ``Matrix4.fromArray`` reads column-major, so the matrix goes out transposed.
    """
    matrix = np.asarray(matrix, dtype=np.float64)
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise ValueError(f"set_transform: expected a finite (4, 4) matrix, got {matrix.shape}")
    return {"type": "set_transform", "path": _check_path(path),
            "matrix": [float(v) for v in matrix.T.reshape(-1)]}


def set_property(path: str, prop: str, value) -> dict:
    """Set ``object[prop] = value`` on the node at ``path`` (e.g. "visible", "position")."""
    return {"type": "set_property", "path": _check_path(path), "property": prop, "value": value}


def set_animation(clips: list, play: bool = True, repetitions: int = 1) -> dict:
    """Load an animation: ``clips`` is a list of ``{"path": str, "clip": three.js clip JSON}``."""
    for c in clips:
        _check_path(c["path"])
    return {"type": "set_animation", "path": "", "animations": clips,
            "options": {"play": bool(play), "repetitions": int(repetitions)}}


def delete(path: str) -> dict:
    return {"type": "delete", "path": _check_path(path)}


def _lower(value):
    """Turn numpy values into msgpack-able ones (arrays -> typed-array ext values)."""
    if isinstance(value, dict):
        return {str(k): _lower(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_lower(v) for v in value]
    if isinstance(value, np.ndarray):
        if value.dtype not in EXT_CODES:
            raise TypeError(f"pack_command: arrays must be one of {sorted(map(str, EXT_CODES))}, "
                            f"got {value.dtype}")
        return umsgpack.Ext(EXT_CODES[value.dtype], np.ascontiguousarray(value).tobytes())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    return value


def pack_command(cmd: dict) -> bytes:
    """Encode one command as the msgpack bytes the viewer's ``handle_command_bytearray`` reads."""
    if not isinstance(cmd, dict) or "type" not in cmd or "path" not in cmd:
        raise ValueError(f"pack_command: expected a command dict with 'type' and 'path', got {cmd!r:.80}")
    return umsgpack.packb(_lower(cmd))


def _raise(value):
    if isinstance(value, dict):
        return {k: _raise(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_raise(v) for v in value]
    if isinstance(value, umsgpack.Ext):
        return np.frombuffer(value.data, dtype=_DTYPE_OF_CODE[value.type]).copy()
    return value


def unpack_command(data: bytes) -> dict:
    """Inverse of ``pack_command`` (typed arrays come back as flat numpy arrays)."""
    return _raise(umsgpack.unpackb(data))
