"""``rwref bench NAME``: every module ``rwref/bench/<name>.py`` that defines
``add_arguments(parser)`` and ``run(args)`` becomes a sub-command."""

from __future__ import annotations

import importlib
import pkgutil


def _bench_modules() -> dict:
    from .. import bench
    found = {}
    for info in pkgutil.iter_modules(bench.__path__):
        if info.name in ("cli", "common") or info.name.startswith("_"):
            continue
        module = importlib.import_module(f"rwref.bench.{info.name}")
        if hasattr(module, "run") and hasattr(module, "add_arguments"):
            found[info.name] = module
    return found


def _with_header(run):
    """Every bench opens with the machine line (CPU, vector extensions, matmul rate)."""
    def run_with_header(args) -> int:
        from .common import machine_header
        print(machine_header(), flush=True)
        return run(args)
    return run_with_header


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="benchmarks (each prints a ratio against a same-run baseline)")
    sp = p.add_subparsers(dest="bench_name", metavar="NAME")
    for name, module in sorted(_bench_modules().items()):
        q = sp.add_parser(name, help=(module.__doc__ or "").strip().split("\n")[0])
        module.add_arguments(q)
        q.set_defaults(func=_with_header(module.run))
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])
