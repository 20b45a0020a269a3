"""Damaged and foreign checkpoints for the bad-input tests (tests/robustness, tests/world).

``DAMAGED_CHECKPOINTS`` maps each kind of damage to the words the loader's error must
contain; ``write_damaged_checkpoint(path, kind)`` writes one.
"""

import numpy as np

from rwref.core.checkpoint import save_checkpoint


def _foreign(path):
    save_checkpoint(path, {"W": np.ones((2, 2), np.float32)}, meta={"model": "something else"})


def write_damaged_checkpoint(path, damage: str) -> None:
    """Write a checkpoint file at ``path`` (a pathlib.Path) with the named damage."""
    if damage == "zero bytes":
        path.write_bytes(b"")
    elif damage == "truncated":
        _foreign(path)
        path.write_bytes(path.read_bytes()[:200])
    elif damage == "pickled":
        np.savez(path, **{"param.W": np.array([{"x": 1}], dtype=object)})
    elif damage == "plain npz":
        np.savez(path, W=np.ones(3))
    elif damage == "meta not JSON":
        np.savez(path, checkpoint_version=np.array(1), meta=np.frombuffer(b"{not json", np.uint8))
    elif damage == "another model's":
        _foreign(path)


DAMAGED_CHECKPOINTS = {
    "zero bytes": "truncated or corrupt", "truncated": "truncated or corrupt",
    "pickled": "holds pickled Python objects", "plain npz": "checkpoint_version",
    "meta not JSON": "not valid JSON", "another model's": "is not a"}
