"""sha256 of every file of a data set, in ``sha256sum`` format ("<hex>  <path>").

Generation is deterministic, so a regenerated synthetic set must reproduce the checksum
file in ``tiny_data/checksums/`` (for the same numpy / OpenCV / zlib builds: JPEG and
deflate bytes depend on the library versions). Symlinks (the ``imgs`` alias of
``samples``) are skipped; their targets are hashed under their real paths. The file can
also be checked with ``cd DIR && sha256sum -c FILE``.
"""

from __future__ import annotations

import hashlib
import os

__all__ = ["dataset_checksums", "format_checksums", "parse_checksums", "compare_checksums"]


def dataset_checksums(root) -> dict:
    """{relative posix path: sha256 hex} of every regular file under ``root``."""
    root = os.fspath(root)
    if not os.path.isdir(root):
        raise FileNotFoundError(f"data set folder not found: {root}")
    out = {}
    for dirpath, dirnames, files in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not os.path.islink(os.path.join(dirpath, d)))
        for fn in sorted(files):
            path = os.path.join(dirpath, fn)
            if os.path.islink(path):
                continue
            h = hashlib.sha256()
            with open(path, "rb") as f:
                for chunk in iter(lambda: f.read(1 << 20), b""):
                    h.update(chunk)
            out[os.path.relpath(path, root).replace(os.sep, "/")] = h.hexdigest()
    return out


def format_checksums(sums: dict) -> str:
    return "".join(f"{sums[p]}  {p}\n" for p in sorted(sums))


def parse_checksums(text: str, where: str = "checksum file") -> dict:
    out = {}
    for i, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        parts = line.split("  ", 1)
        if len(parts) != 2 or len(parts[0]) != 64:
            raise ValueError(f"{where}: line {i} is not '<sha256>  <path>': {line!r}")
        out[parts[1]] = parts[0]
    return out


def compare_checksums(expected: dict, actual: dict) -> list:
    """Human-readable differences (empty list when identical)."""
    diffs = [f"missing: {p}" for p in sorted(set(expected) - set(actual))]
    diffs += [f"unexpected: {p}" for p in sorted(set(actual) - set(expected))]
    diffs += [f"changed: {p}" for p in sorted(set(expected) & set(actual))
              if expected[p] != actual[p]]
    return diffs
