"""The registry of reference-output cases (DESIGN.md §8).

A case is a function ``make(rng) -> dict[str, np.ndarray]`` that builds float64
inputs from ``rng``, runs forward and backward, and returns every array a
cross-checker needs, under these key prefixes:

    input.<name>        what goes in (parameters too: ``input.W``)
    cotangent.<name>    the fixed cotangent dL/d(output) used for the gradients
    intermediate.<name> values inside the op, to find the first divergence
    output.<name>       what comes out
    grad.<name>         dL/d<name> for every differentiable input
    trajectory.<name>   model cases: the loss over a few optimiser steps

Cases live in modules ``rwref/reference/cases_<component>.py`` which register
them with the decorator below; they are discovered automatically.

    @register("conv2d", eqs=[], seed=1)
    def conv2d_case(rng):
        ...
        return {"input.x": x, "output.y": y, "grad.x": dx, ...}
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = ["Case", "register", "all_cases", "KEY_PREFIXES"]

KEY_PREFIXES = ("input", "cotangent", "intermediate", "output", "grad", "trajectory")


@dataclass(frozen=True)
class Case:
    name: str
    make: Callable[[np.random.Generator], dict]
    eqs: tuple = ()
    seed: int = 0
    rtol: float = 1e-9     # recomputation on another machine: BLAS order changes the last bits
    atol: float = 1e-11
    description: str = ""
    extra_tolerances: dict = field(default_factory=dict)  # key prefix -> (rtol, atol)

    def run(self) -> dict:
        arrays = self.make(np.random.default_rng(self.seed))
        for key, value in arrays.items():
            prefix = key.split(".", 1)[0]
            if prefix not in KEY_PREFIXES or "." not in key:
                raise ValueError(f"reference case {self.name}: key {key!r} must start with one of "
                                 f"{KEY_PREFIXES} followed by '.'")
            if not isinstance(value, np.ndarray):
                raise TypeError(f"reference case {self.name}: {key} is {type(value).__name__}, "
                                "not an ndarray")
            if value.dtype == object:
                raise TypeError(f"reference case {self.name}: {key} has dtype object")
        return arrays

    def tolerance_for(self, key: str) -> tuple:
        prefix = key.split(".", 1)[0]
        return self.extra_tolerances.get(prefix, (self.rtol, self.atol))


_CASES: dict[str, Case] = {}


def register(name: str, eqs=(), seed: int = 0, rtol: float = 1e-9, atol: float = 1e-11,
             description: str = "", extra_tolerances: dict | None = None):
    """Decorator: register ``make(rng)`` as reference case ``name``."""
    def deco(make):
        if name in _CASES:
            raise ValueError(f"reference case {name!r} registered twice")
        _CASES[name] = Case(name, make, tuple(eqs), seed, rtol, atol,
                            description or (make.__doc__ or "").strip().split("\n")[0],
                            dict(extra_tolerances or {}))
        return make
    return deco


def all_cases() -> dict[str, Case]:
    """Import every ``rwref.reference.cases_*`` module and return the registry."""
    from rwref import reference
    for info in pkgutil.iter_modules(reference.__path__):
        if info.name.startswith("cases_"):
            importlib.import_module(f"rwref.reference.{info.name}")
    return dict(sorted(_CASES.items()))
