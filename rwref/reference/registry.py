"""The registry of reference-output cases (DESIGN.md §8) and their key scheme.

A case is a function ``make(rng) -> dict[str, np.ndarray]`` that builds float64
inputs from ``rng``, runs forward and backward, and returns every array a
cross-checker needs. Every case uses one key scheme (reference version 2):

    input.<name>              what goes in that is data (x, images, targets, sizes, flags)
    param.<name>              learnable parameters (weights, codebooks, opacities of a layer)
    cotangent.<name>          the fixed cotangent dL/d(output) the gradients are taken for
    intermediate.<NN>.<name>  values inside the op, numbered 01, 02, ... in forward order,
                              so the first divergent one is the first to debug
    output.<name>             what comes out
    grad.input.<name>         dL/d input.<name>, for every differentiable input
    grad.param.<name>         dL/d param.<name>, for every parameter
    trajectory.<name>         model cases: values over a few optimiser steps

Build the dict with :func:`case_arrays`, which numbers the intermediates and checks
that every ``grad.input.X`` has its ``input.X`` (and ``grad.param.X`` its ``param.X``).

Cases live in modules ``rwref/reference/cases_<component>.py`` which register them
with the decorator below; they are discovered automatically.

    @register("conv2d", eqs=[], seed=1)
    def conv2d_case(rng):
        ...
        return case_arrays(inputs={"x": x}, params={"W": W, "b": b}, ...)

Tolerances: ``rtol``/``atol`` are for recomputing the case in float64 on another
machine (BLAS order changes the last bits). ``float32`` maps key globs to the
(rtol, atol) a correct float32 implementation is expected to meet; ``rwref reference
compare --dtype float32`` uses them.
"""

from __future__ import annotations

import fnmatch
import importlib
import pkgutil
import re
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = ["Case", "register", "all_cases", "case_arrays", "case_group", "key_kind", "KEY_KINDS",
           "FLOAT32_DEFAULT"]

# In pipeline order: the order keys are listed and compared in.
KEY_KINDS = ("input", "param", "cotangent", "intermediate", "output", "grad.input",
             "grad.param", "trajectory")
_INTERMEDIATE = re.compile(r"^intermediate\.(\d{2,3})\.(.+)$")

# What a float32 port meets on most cases (float32 has 24 bits, ~6e-8 relative; sums over
# a few hundred terms and a backward pass lose 2-3 digits). Cases add their own globs.
FLOAT32_DEFAULT = {"*": (1e-4, 1e-6)}


def key_kind(key: str) -> str:
    """The kind of a key (``grad.input.x`` -> ``grad.input``), or ValueError."""
    for kind in sorted(KEY_KINDS, key=len, reverse=True):
        if key.startswith(kind + ".") and len(key) > len(kind) + 1:
            return kind
    raise ValueError(f"key {key!r} must start with one of {', '.join(k + '.' for k in KEY_KINDS)}")


def case_arrays(inputs: dict | None = None, params: dict | None = None,
                cotangents: dict | None = None, intermediates: list | None = None,
                outputs: dict | None = None, grad_inputs: dict | None = None,
                grad_params: dict | None = None, trajectory: dict | None = None) -> dict:
    """The arrays of a case under the v2 key scheme (module docstring).

    ``intermediates`` is a list of (name, array) in forward order; the k-th becomes
    ``intermediate.<k>.<name>`` (two digits, three above 99). Every value becomes a
    NumPy array (bools and integers keep their dtype; Python scalars become 0-d).
    """
    out: dict = {}
    groups = [("input", inputs), ("param", params), ("cotangent", cotangents),
              ("output", outputs), ("grad.input", grad_inputs), ("grad.param", grad_params),
              ("trajectory", trajectory)]
    for kind, values in groups:
        for name, value in (values or {}).items():
            out[f"{kind}.{name}"] = np.asarray(value)
    items = list(intermediates or [])
    width = 2 if len(items) < 100 else 3
    for k, (name, value) in enumerate(items, start=1):
        out[f"intermediate.{k:0{width}d}.{name}"] = np.asarray(value)
    return out


def case_group(arrays: dict, kind: str) -> dict:
    """The arrays of one kind, keys without their prefix: ``case_group(a, "input")`` ->
    {"x": a["input.x"], ...} (how a case's rerun hook reads its stored inputs back)."""
    return {k[len(kind) + 1:]: v for k, v in arrays.items() if k.startswith(kind + ".")}


def _validate(name: str, arrays: dict) -> None:
    numbers = []
    for key, value in arrays.items():
        try:
            kind = key_kind(key)
        except ValueError as e:
            raise ValueError(f"reference case {name}: {e}") from None
        if not isinstance(value, np.ndarray):
            raise TypeError(f"reference case {name}: {key} is {type(value).__name__}, "
                            "not an ndarray")
        if value.dtype == object or value.dtype.kind in "cUSV":
            raise TypeError(f"reference case {name}: {key} has dtype {value.dtype}")
        if kind == "intermediate":
            m = _INTERMEDIATE.match(key)
            if not m:
                raise ValueError(f"reference case {name}: {key!r} must be "
                                 f"intermediate.<NN>.<name> (numbered in forward order)")
            numbers.append(int(m.group(1)))
        if kind in ("grad.input", "grad.param"):
            base = kind.split(".")[1] + key[len(kind):]
            if base not in arrays:
                raise ValueError(f"reference case {name}: {key} has no {base}")
    if sorted(numbers) != list(range(1, len(numbers) + 1)):
        raise ValueError(f"reference case {name}: intermediates must be numbered 1..{len(numbers)} "
                         f"without gaps, got {sorted(numbers)}")


@dataclass(frozen=True)
class Case:
    name: str
    make: Callable[[np.random.Generator], dict]
    eqs: tuple = ()
    seed: int = 0
    rtol: float = 1e-9
    atol: float = 1e-11
    description: str = ""
    extra_tolerances: dict = field(default_factory=dict)  # key glob -> (rtol, atol), float64
    float32: dict = field(default_factory=lambda: dict(FLOAT32_DEFAULT))  # key glob -> (rtol, atol)

    def run(self) -> dict:
        arrays = self.make(np.random.default_rng(self.seed))
        _validate(self.name, arrays)
        return arrays

    def tolerance_for(self, key: str) -> tuple:
        return match_tolerance(key, self.extra_tolerances, (self.rtol, self.atol))


def match_tolerance(key: str, globs: dict, default: tuple) -> tuple:
    """The (rtol, atol) of the longest glob in ``globs`` matching ``key``, else ``default``.

    A bare prefix such as ``trajectory`` matches its keys too (``trajectory.*``)."""
    best, best_len = default, -1
    for pattern, tol in globs.items():
        pats = [pattern] if any(c in pattern for c in "*?[") else [pattern, pattern + ".*"]
        if any(fnmatch.fnmatchcase(key, p) for p in pats) and len(pattern) > best_len:
            best, best_len = tuple(tol), len(pattern)
    return best


_CASES: dict[str, Case] = {}


def _first_paragraph(doc: str | None) -> str:
    """The docstring's first paragraph on one line (the manifest's description)."""
    return " ".join((doc or "").strip().split("\n\n")[0].split())


def register(name: str, eqs=(), seed: int = 0, rtol: float = 1e-9, atol: float = 1e-11,
             description: str = "", extra_tolerances: dict | None = None,
             float32: dict | None = None):
    """Decorator: register ``make(rng)`` as reference case ``name``.

    ``float32`` adds key globs to :data:`FLOAT32_DEFAULT` (the more specific glob wins)."""
    def deco(make):
        if name in _CASES:
            raise ValueError(f"reference case {name!r} registered twice")
        f32 = dict(FLOAT32_DEFAULT)
        f32.update(float32 or {})
        _CASES[name] = Case(name, make, tuple(eqs), seed, rtol, atol,
                            description or _first_paragraph(make.__doc__),
                            dict(extra_tolerances or {}), f32)
        return make
    return deco


def all_cases() -> dict[str, Case]:
    """Import every ``rwref.reference.cases_*`` module and return the registry."""
    from .. import reference
    for info in pkgutil.iter_modules(reference.__path__):
        if info.name.startswith("cases_"):
            importlib.import_module(f"rwref.reference.{info.name}")
    return dict(sorted(_CASES.items()))
