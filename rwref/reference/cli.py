"""``rwref reference export|check|compare|list``."""

from __future__ import annotations

from pathlib import Path

from ..cli_args import nonneg_float, positive_int
from . import io
from .registry import all_cases


def register(subparsers) -> None:
    p = subparsers.add_parser("reference", help="export, check and compare reference outputs")
    sp = p.add_subparsers(dest="reference_command", metavar="ACTION")

    e = sp.add_parser("export", help="recompute every case and write tiny_data/reference/v<N>")
    e.add_argument("--root", type=Path, default=None, help="default: tiny_data/reference")
    e.add_argument("--version", type=positive_int, default=io.CURRENT_VERSION)
    e.add_argument("--case", action="append", help="only this case (repeatable)")
    e.set_defaults(func=_export)

    c = sp.add_parser("check", help="recompute every stored case and compare (exit 1 on mismatch)")
    c.add_argument("--root", type=Path, default=None)
    c.add_argument("--version", type=positive_int, default=io.CURRENT_VERSION)
    c.add_argument("--case", action="append")
    c.set_defaults(func=_check)

    m = sp.add_parser("compare", help="compare a foreign THEIRS.npz with our case (exit 1 on mismatch)")
    m.add_argument("theirs", type=Path)
    m.add_argument("--case", default=None, help="default: the file's stem")
    m.add_argument("--root", type=Path, default=None)
    m.add_argument("--version", type=positive_int, default=io.CURRENT_VERSION)
    m.add_argument("--rtol", type=nonneg_float, default=None, help="e.g. 1e-4 for float32")
    m.add_argument("--atol", type=nonneg_float, default=None)
    m.set_defaults(func=_compare)

    ls = sp.add_parser("list", help="list the registered cases")
    ls.set_defaults(func=_list)
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])


def _export(args) -> int:
    cmd = "rwref reference export" + "".join(f" --case {c}" for c in (args.case or []))
    folder = io.export(args.root, args.version, args.case, command=cmd)
    print(f"wrote {folder}")
    return 0


def _check(args) -> int:
    return 0 if io.check(args.root, args.version, args.case) else 1


def _compare(args) -> int:
    return 0 if io.compare(args.theirs, args.case, args.root, args.version, args.rtol,
                           args.atol) else 1


def _list(args) -> int:
    for name, case in all_cases().items():
        eqs = ",".join(str(e) for e in case.eqs) or "-"
        print(f"{name:<28} Eq. {eqs:<10} {case.description}")
    return 0
