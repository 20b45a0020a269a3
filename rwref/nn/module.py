"""Parameter containers: the small classes that hold arrays and compose op pairs.

A module keeps its learnable arrays in ``self.params`` (named float arrays) and
never keeps activations: everything the backward needs goes into the cache
that ``forward`` returns.

    y, cache = module.forward(x=x)
    dinputs, grads = module.backward(dy, cache)   # grads.keys() == params.keys()

Composition: ``parent.add("enc", child)`` moves the child's arrays into the
parent's dict under ``enc.<name>`` and turns ``child.params`` into a *view* of
that dict. There is then exactly one store of arrays (the root's), which the
optimiser, the checkpoint code and the gradcheck all update, and every child
reads through it. Initialisation always takes an explicit
``np.random.Generator``; nothing reads global random state.
"""

from __future__ import annotations

from collections.abc import MutableMapping

import numpy as np

__all__ = ["Module", "PrefixView", "init_uniform_fan_in", "init_normal", "prefix_grads"]


class PrefixView(MutableMapping):
    """``view[k]`` is ``base[prefix + k]``: a child's window on its root's params."""

    def __init__(self, base: MutableMapping, prefix: str):
        self.base, self.prefix = base, prefix

    def __getitem__(self, k):
        return self.base[self.prefix + k]

    def __setitem__(self, k, v):
        self.base[self.prefix + k] = v

    def __delitem__(self, k):
        del self.base[self.prefix + k]

    def __iter__(self):
        n = len(self.prefix)
        return (k[n:] for k in list(self.base) if k.startswith(self.prefix))

    def __len__(self):
        return sum(1 for _ in self)


class Module:
    """Base class: a named parameter dict, optionally shared with children."""

    def __init__(self):
        self.params: MutableMapping = {}

    def add(self, name: str, child: "Module") -> "Module":
        """Adopt ``child``: its params become ``self.params['name.<k>']``."""
        for k in list(child.params):
            self.params[f"{name}.{k}"] = child.params[k]
        child._rebase(PrefixView(self.params, name + "."))
        setattr(self, name, child)
        return child

    def _rebase(self, view: MutableMapping) -> None:
        self.params = view
        for attr, value in vars(self).items():
            if isinstance(value, Module) and attr != "params":
                value._rebase(PrefixView(view, attr + "."))

    def num_params(self) -> int:
        return int(sum(v.size for v in self.params.values()))

    def astype(self, dtype) -> "Module":
        """Cast every parameter (e.g. to float64 for a gradcheck)."""
        for k in list(self.params):
            self.params[k] = np.asarray(self.params[k], dtype=dtype)
        return self


def prefix_grads(name: str, grads: dict) -> dict:
    """Prefix a child's grads dict with ``name.`` (the inverse of ``add``)."""
    return {f"{name}.{k}": v for k, v in grads.items()}


def init_uniform_fan_in(rng: np.random.Generator, shape: tuple, fan_in: int,
                        dtype=np.float32) -> np.ndarray:
    """Kaiming-uniform init: U(-b, b) with b = sqrt(3 / fan_in) (unit-variance output
    for unit-variance input of a linear map)."""
    bound = np.sqrt(3.0 / max(fan_in, 1))
    return rng.uniform(-bound, bound, size=shape).astype(dtype)


def init_normal(rng: np.random.Generator, shape: tuple, std: float, dtype=np.float32) -> np.ndarray:
    return (rng.standard_normal(shape) * std).astype(dtype)
