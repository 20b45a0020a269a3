"""Finite-difference gradient check (the one shared helper, DESIGN.md §3).

For an op ``outputs, cache = forward(**inputs)`` with backward
``grads = backward(doutputs, cache)`` we draw a random cotangent ``dy`` for
every output and define the scalar

    L(inputs) = sum_k sum(y_k * dy_k).

The analytic gradient dL/dx is then exactly ``backward(dy, cache)``. The numeric
one is the central difference on **every entry** of every checked input,

    dL/dx[i] ~= sum_k sum((y_k(x + e_i eps) - y_k(x - e_i eps)) * dy_k) / (2 eps).

(Subtracting the outputs before reducing keeps round-off at the level of one
output entry rather than of the whole sum.)

The error of an entry is

    err[i] = |a[i] - n[i]| / max(|a[i]|, |n[i]|, floor)

which is a relative error for gradients larger than ``floor`` and an absolute
error (scaled by 1/floor) for tiny ones, where a relative error is pure
round-off. An op passes when ``max err <= rtol``. Tolerances come from the one
table ``TOLERANCES`` below; a looser entry carries a comment saying why.

Backward functions return a NamedTuple (or dict) whose fields are ``d<name>``
for every differentiable input ``name``. Modules (see ``rwref.nn.module``) are
checked with :func:`gradcheck_module`, which perturbs their parameters too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = ["TOLERANCES", "Tolerance", "GradcheckReport", "gradcheck", "assert_gradcheck",
           "gradcheck_module", "assert_gradcheck_module", "random_cotangent"]


@dataclass(frozen=True)
class Tolerance:
    eps: float = 1e-5      # central-difference step (float64)
    rtol: float = 1e-6     # max allowed err (see module docstring)
    floor: float = 1e-2    # gradients below this are compared absolutely


TOLERANCES: dict[str, Tolerance] = {
    # Smooth ops at O(1) inputs: truncation error eps^2 f'''/6 ~ 1e-11,
    # round-off ~ 1e-16 |y| / eps ~ 1e-11. Both far below rtol.
    "default": Tolerance(),
    # Whole models chain many ops; each adds round-off, and the outputs are sums
    # over many terms, so round-off of one output entry is ~1e-14 rather than
    # 1e-16. Still 100x below the accuracy we ask of a single op's error budget.
    "model": Tolerance(eps=1e-5, rtol=1e-5, floor=1e-2),
}


@dataclass
class InputReport:
    name: str
    max_abs: float
    max_rel: float
    worst_index: tuple
    analytic: float
    numeric: float


@dataclass
class GradcheckReport:
    tol: Tolerance
    inputs: list[InputReport] = field(default_factory=list)

    @property
    def max_rel(self) -> float:
        return max((r.max_rel for r in self.inputs), default=0.0)

    @property
    def passed(self) -> bool:
        return bool(self.inputs) and self.max_rel <= self.tol.rtol

    def __str__(self) -> str:
        lines = [f"gradcheck {'PASSED' if self.passed else 'FAILED'} (rtol={self.tol.rtol:g}, "
                 f"eps={self.tol.eps:g}, floor={self.tol.floor:g})"]
        for r in self.inputs:
            lines.append(f"  d{r.name}: max_abs={r.max_abs:.3e} max_rel={r.max_rel:.3e} "
                         f"worst at {r.worst_index}: analytic={r.analytic:.10g} "
                         f"numeric={r.numeric:.10g}")
        return "\n".join(lines)


def random_cotangent(outputs, rng: np.random.Generator):
    """A standard-normal cotangent with the structure of ``outputs``."""
    if isinstance(outputs, np.ndarray):
        return rng.standard_normal(outputs.shape)
    if isinstance(outputs, dict):
        return {k: random_cotangent(v, rng) for k, v in outputs.items()}
    if isinstance(outputs, tuple) and not hasattr(outputs, "_fields"):
        return tuple(random_cotangent(v, rng) for v in outputs)
    if hasattr(outputs, "_fields"):
        return type(outputs)(*(random_cotangent(v, rng) for v in outputs))
    if np.isscalar(outputs):
        return float(rng.standard_normal())
    raise TypeError(f"gradcheck: unsupported output type {type(outputs).__name__}")


def _flatten(outputs) -> list[np.ndarray]:
    if isinstance(outputs, np.ndarray):
        return [outputs]
    if np.isscalar(outputs):
        return [np.asarray(outputs, dtype=np.float64)]
    if isinstance(outputs, dict):
        return [a for k in outputs for a in _flatten(outputs[k])]
    return [a for v in outputs for a in _flatten(v)]


def _pairing(outputs_plus, outputs_minus, cotangent, eps) -> float:
    total = 0.0
    for yp, ym, dy in zip(_flatten(outputs_plus), _flatten(outputs_minus), _flatten(cotangent)):
        total += float(np.sum((np.asarray(yp, np.float64) - np.asarray(ym, np.float64)) * dy))
    return total / (2.0 * eps)


def _grad_of(grads, name: str):
    key = "d" + name
    if isinstance(grads, dict):
        if key in grads:
            return grads[key]
        if name in grads:
            return grads[name]
        raise KeyError(f"gradcheck: backward returned no '{key}' (keys: {sorted(grads)})")
    if hasattr(grads, "_fields"):
        if key in grads._fields:
            return getattr(grads, key)
        raise KeyError(f"gradcheck: backward returned no '{key}' (fields: {grads._fields})")
    raise TypeError("gradcheck: backward must return a NamedTuple or dict of d<name> grads")


def _compare(name, analytic, numeric, tol) -> InputReport:
    analytic = np.asarray(analytic, dtype=np.float64)
    if analytic.shape != numeric.shape:
        raise ValueError(f"gradcheck: d{name} has shape {analytic.shape}, input has {numeric.shape}")
    abs_err = np.abs(analytic - numeric)
    denom = np.maximum(np.maximum(np.abs(analytic), np.abs(numeric)), tol.floor)
    rel = abs_err / denom
    if rel.size == 0:
        return InputReport(name, 0.0, 0.0, (), 0.0, 0.0)
    worst = np.unravel_index(int(np.argmax(rel)), rel.shape)
    worst = tuple(int(i) for i in worst)
    return InputReport(name, float(abs_err.max()), float(rel.max()), worst,
                       float(analytic[worst]), float(numeric[worst]))


def gradcheck(forward: Callable, backward: Callable, inputs: dict, wrt: list[str] | None = None,
              rng: np.random.Generator | None = None, tol: str | Tolerance = "default",
              cotangent=None) -> GradcheckReport:
    """Check ``backward`` against central differences of ``forward`` on every entry.

    forward(**inputs) -> (outputs, cache); backward(doutputs, cache) -> grads with
    fields ``d<name>``. ``wrt`` defaults to every float64 array in ``inputs``.
    All checked inputs must be float64. Inputs must not be modified by forward.
    """
    tol = TOLERANCES[tol] if isinstance(tol, str) else tol
    rng = rng if rng is not None else np.random.default_rng(0)
    if wrt is None:
        wrt = [k for k, v in inputs.items() if isinstance(v, np.ndarray) and v.dtype == np.float64]
    for name in wrt:
        if inputs[name].dtype != np.float64:
            raise TypeError(f"gradcheck: input '{name}' must be float64, got {inputs[name].dtype}")
    snapshot = {k: v.copy() for k, v in inputs.items() if isinstance(v, np.ndarray)}
    outputs, cache = forward(**inputs)
    for k, v in snapshot.items():
        if not np.array_equal(v, inputs[k], equal_nan=True):
            raise AssertionError(f"gradcheck: forward modified its input '{k}' in place")
    dy = cotangent if cotangent is not None else random_cotangent(outputs, rng)
    grads = backward(dy, cache)
    report = GradcheckReport(tol)
    for name in wrt:
        analytic = _grad_of(grads, name)
        x = inputs[name].copy()
        numeric = np.zeros_like(x)
        trial = dict(inputs)
        trial[name] = x
        for idx in np.ndindex(x.shape):
            orig = x[idx]
            x[idx] = orig + tol.eps
            out_p, _ = forward(**trial)
            x[idx] = orig - tol.eps
            out_m, _ = forward(**trial)
            x[idx] = orig
            numeric[idx] = _pairing(out_p, out_m, dy, tol.eps)
        report.inputs.append(_compare(name, analytic, numeric, tol))
    return report


def assert_gradcheck(*args, **kwargs) -> GradcheckReport:
    """:func:`gradcheck` that raises ``AssertionError`` with the report on failure."""
    report = gradcheck(*args, **kwargs)
    if not report.passed:
        raise AssertionError(str(report))
    return report


def gradcheck_module(module, inputs: dict, wrt_inputs: list[str] | None = None,
                     rng: np.random.Generator | None = None,
                     tol: str | Tolerance = "default") -> GradcheckReport:
    """Gradcheck a module's ``forward(**inputs)`` / ``backward(dy, cache)`` pair.

    ``module.backward`` returns ``(dinputs, grads)`` where ``dinputs`` has fields
    ``d<name>`` for the differentiable inputs and ``grads`` has exactly the keys
    of ``module.params``. Every parameter entry and every ``wrt_inputs`` entry is
    checked.
    """
    param_names = list(module.params)
    if wrt_inputs is None:
        wrt_inputs = [k for k, v in inputs.items()
                      if isinstance(v, np.ndarray) and v.dtype == np.float64]
    clash = set(param_names) & set(inputs)
    if clash:
        raise ValueError(f"gradcheck_module: input names clash with params: {sorted(clash)}")
    original = {k: v for k, v in module.params.items()}

    def forward(**arrays):
        module.params.update({k: arrays[k] for k in param_names})
        return module.forward(**{k: arrays[k] for k in inputs})

    def backward(dy, cache):
        dinputs, grads = module.backward(dy, cache)
        if set(grads) != set(param_names):
            raise AssertionError(f"grads keys {sorted(grads)} != params keys {sorted(param_names)}")
        merged = {"d" + k: v for k, v in grads.items()}
        for name in wrt_inputs:
            merged["d" + name] = _grad_of(dinputs, name)
        return merged

    arrays = dict(inputs)
    arrays.update({k: np.array(v, dtype=np.float64) for k, v in original.items()})
    try:
        return gradcheck(forward, backward, arrays, wrt=wrt_inputs + param_names, rng=rng, tol=tol)
    finally:
        module.params.update(original)


def assert_gradcheck_module(*args, **kwargs) -> GradcheckReport:
    report = gradcheck_module(*args, **kwargs)
    if not report.passed:
        raise AssertionError(str(report))
    return report
