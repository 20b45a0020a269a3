"""The data splits: which scenes are train, val and test, read one way everywhere.

Occ3D's ``annotations.json`` lists scenes under ``train_split`` and ``val_split``. The
synthetic town adds a third list, ``test_split``: scenes that nothing is tuned on
(steps, thresholds and settings are chosen on val; the tables are reported on test).
The key is written only when the list is non-empty, so a set without test scenes keeps
the exact bytes of the Occ3D layout, and real nuScenes-mini/Occ3D (train and val only)
reads unchanged.

``"all"`` means every listed scene: train, then val, then test.
"""

from __future__ import annotations

SPLITS = ("train", "val", "test")
SPLIT_CHOICES = SPLITS + ("all",)      # what --split accepts
ANNOTATION_KEYS = {"train": "train_split", "val": "val_split", "test": "test_split"}


def check_split_name(split: str) -> str:
    if split not in SPLIT_CHOICES:
        raise ValueError(f"split must be one of {', '.join(repr(s) for s in SPLIT_CHOICES)}, "
                         f"got {split!r}")
    return split


def split_lists(ann: dict) -> dict:
    """{"train": [...], "val": [...], "test": [...]} from annotations (test may be [])."""
    return {s: list(ann.get(ANNOTATION_KEYS[s], [])) for s in SPLITS}


def has_test_split(ann: dict) -> bool:
    return bool(ann.get(ANNOTATION_KEYS["test"]))


def split_scenes(ann: dict, split: str, where: str = "annotations.json") -> list:
    """The scene names of ``split`` in listed order.

    A data set without test scenes raises for ``split="test"`` instead of returning an
    empty list: an evaluation on zero samples would print a table of nothing.
    """
    check_split_name(split)
    lists = split_lists(ann)
    if split == "test" and not lists["test"]:
        raise ValueError(f"{where}: this data set has no test split (no 'test_split' scenes; "
                         "Occ3D and nuScenes-mini define train and val only): use --split val")
    if split == "all":
        return lists["train"] + lists["val"] + lists["test"]
    return lists[split]


def report_split(ann: dict) -> str:
    """The split tables are reported on: test when the data set has one, else val."""
    return "test" if has_test_split(ann) else "val"


def annotation_split_fields(split: dict) -> dict:
    """{"train_split": ..., "val_split": ...[, "test_split": ...]} for annotations.json."""
    out = {ANNOTATION_KEYS["train"]: list(split.get("train", [])),
           ANNOTATION_KEYS["val"]: list(split.get("val", []))}
    if split.get("test"):
        out[ANNOTATION_KEYS["test"]] = list(split["test"])
    return out
