"""The ``rwref`` command.

Each sub-package that has commands provides a module ``rwref.<pkg>.cli`` with
``register(subparsers, groups)``; it adds its sub-commands with
``set_defaults(func=...)``. ``groups`` maps the shared verbs ("train", "eval")
to their sub-parser objects, so ``rwref train vae`` and ``rwref train world`` can
live in different packages. (A module's ``register`` may also take only
``subparsers``.) This file only discovers those modules; components never edit it.
Every module listed in ``COMMAND_MODULES`` must exist: a missing one is an
``ImportError`` that names it, never a command silently left out of ``rwref --help``.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import inspect
import sys

# Shared verbs whose targets come from several packages.
GROUPS = {"train": "train a model (img2occ, vae, world)",
          "eval": "evaluate and write paper-style tables"}

# Order is the order of `rwref --help`.
COMMAND_MODULES = [
    "rwref.pipeline.cli",
    "rwref.data.cli",
    "rwref.img2occ.cli",
    "rwref.amvae.cli",
    "rwref.world.cli",
    "rwref.viz.cli",
    "rwref.export.cli",
    "rwref.occ_render.cli",
    "rwref.reference.cli",
    "rwref.bench.cli",
    "rwref.notebook_export",
]


def _command_module(name: str):
    """Import a listed command module; a missing one is an error that names it."""
    try:
        found = importlib.util.find_spec(name) is not None
    except ModuleNotFoundError as e:   # a parent package is missing too (or a dependency of it)
        if not (name == e.name or name.startswith(f"{e.name}.")):
            raise
        found = False
    if not found:
        raise ImportError(f"rwref.cli: command module {name!r} (COMMAND_MODULES) does not exist",
                          name=name)
    return importlib.import_module(name)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rwref",
        description="RenderWorld reference implementation (NumPy + Numba, hand-derived gradients).")
    from . import __version__
    parser.add_argument("--version", action="version", version=f"rwref {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    groups = {}
    for verb, text in GROUPS.items():
        g = sub.add_parser(verb, help=text)
        g.set_defaults(func=lambda args, g=g: (g.print_help(), 0)[1])
        groups[verb] = g.add_subparsers(dest=f"{verb}_target", metavar="WHAT")
    for name in COMMAND_MODULES:
        register = _command_module(name).register
        if len(inspect.signature(register).parameters) >= 2:
            register(sub, groups)
        else:
            register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        from .core.runtime import quiet_blas_threads, tune_allocator
        quiet_blas_threads()  # before NumPy is imported: idle OpenBLAS threads sleep (rwref/core/runtime.py)
        tune_allocator()      # reuse freed memory instead of re-faulting it (rwref/core/runtime.py)
        parser = build_parser()   # imports every command module: a Ctrl-C can land here too
        try:
            args = parser.parse_args(argv)
        except SystemExit as e:   # a usage error (printed by argparse) or --help: its status
            return int(e.code or 0) if not isinstance(e.code, str) else 2
        if not getattr(args, "func", None):
            parser.print_help()
            return 0 if args.command is None else 2
        rc = args.func(args)
    except KeyboardInterrupt:
        print("interrupted; re-run the same command to resume from the last checkpoint",
              file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
