"""One interface for the three stages' model specs, and its checks written once.

Each stage's spec (``img2occ.model.ModelSpec``, ``amvae.tokenizer_config.TokenizerConfig``,
``world.model.WorldModelSpec``) is a frozen dataclass with the same three methods:

    Spec.from_preset(preset, **overrides)   the sizes of a preset (a Preset or its name)
    spec.to_meta() -> dict                  JSON-able; what a checkpoint's meta stores
    Spec.from_meta(d)                       the inverse, checked (ValueError naming the key)

and implements them with the functions below. A checkpoint must rebuild exactly the
model it was saved from, so ``from_meta`` is strict: an unknown key, a missing key or a
value of the wrong type is an error, never a silent default (a default that differs
from what the checkpoint trained with would build another model, or the right shapes
with another behaviour). The one exception is a key a spec gained after checkpoints
had been written: the stage passes it in ``legacy`` with the value those checkpoints
were trained with.

JSON turns tuples into lists; ``to_meta`` writes lists and ``from_meta`` turns them
back, so ``Spec.from_meta(spec.to_meta()) == spec``.
"""

from __future__ import annotations

import dataclasses
import typing

__all__ = ["resolve_preset", "spec_with_overrides", "spec_to_meta", "spec_from_meta"]


def resolve_preset(preset):
    """A ``rwref.config.Preset``, given one or its name ("smoke", "tiny", "paper")."""
    from ..config import Preset, get_preset
    if isinstance(preset, str):
        return get_preset(preset)
    if not isinstance(preset, Preset):
        raise ValueError(f"preset: expected a Preset or a preset name, got "
                         f"{type(preset).__name__}")
    return preset


def spec_with_overrides(spec, overrides: dict, what: str):
    """``dataclasses.replace(spec, **overrides)``; an override that is not a field of the
    spec is a ValueError naming it (rather than replace's TypeError)."""
    if not overrides:
        return spec
    fields = {f.name for f in dataclasses.fields(spec)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"{what}: unknown override {_names(unknown)}; the fields are "
                         f"{', '.join(sorted(fields))}")
    return dataclasses.replace(spec, **overrides)


def spec_to_meta(spec) -> dict:
    """The spec's fields as a JSON-able dict, tuples written as lists (field order kept)."""
    return {f.name: _to_json(getattr(spec, f.name)) for f in dataclasses.fields(spec)}


def spec_from_meta(cls, meta, what: str, legacy: dict | None = None):
    """Rebuild ``cls`` (a dataclass) from ``meta`` (what ``spec_to_meta`` wrote).

    Checked, each failure a ValueError that starts with ``what`` and names the key:
    ``meta`` is a dict; every key is a field of ``cls``; every field is present or
    listed in ``legacy`` (field -> the value checkpoints made before the field existed
    were trained with); every value has the field's type (int, float, bool, str, or a
    tuple of numbers written as a JSON list). The class's own ``__post_init__`` checks
    of the values follow; their ValueError or TypeError comes back as a ValueError
    with the same ``what`` in front.
    """
    if not isinstance(meta, dict):
        raise ValueError(f"{what}: expected a dict of the spec's fields, got "
                         f"{type(meta).__name__}")
    fields = [f.name for f in dataclasses.fields(cls)]
    legacy = legacy or {}
    unknown = sorted(set(meta) - set(fields))
    if unknown:
        raise ValueError(f"{what}: unknown {_names(unknown)} (this version's fields: "
                         f"{', '.join(fields)})")
    missing = [k for k in fields if k not in meta and k not in legacy]
    if missing:
        raise ValueError(f"{what}: lacks {_names(missing)}")
    hints = typing.get_type_hints(cls)
    values = {}
    for name in fields:
        value = meta[name] if name in meta else legacy[name]
        values[name] = _checked(what, name, value, hints.get(name))
    try:
        return cls(**values)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{what}: {exc}") from None


def _names(keys) -> str:
    """"key 'a'" or "keys 'a', 'b'"."""
    keys = list(keys)
    return ("key " if len(keys) == 1 else "keys ") + ", ".join(repr(k) for k in keys)


def _to_json(value):
    if isinstance(value, tuple):
        return [_to_json(v) for v in value]
    return value


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _checked(what: str, name: str, value, hint):
    """``value`` if it fits the field's type ``hint`` (a JSON list becomes a tuple)."""
    if hint is bool:
        ok = isinstance(value, bool)
        want = "true or false"
    elif hint is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
        want = "an integer"
    elif hint is float:
        ok = _is_number(value)
        want = "a number"
    elif hint is str:
        ok = isinstance(value, str)
        want = "a string"
    elif hint is tuple:
        ok = isinstance(value, (list, tuple)) and all(_is_number(v) for v in value)
        want = "a list of numbers"
        if ok:
            value = tuple(value)
    else:                       # a type the meta does not hold: left to the class
        return value
    if not ok:
        raise ValueError(f"{what}: key {name!r} must be {want}, got {value!r}")
    return value
