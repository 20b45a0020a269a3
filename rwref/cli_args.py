"""argparse types for the numbers our commands take: a bad value is a one-line usage error.

Without them, ``--checkpoint-every 0`` ended in a ZeroDivisionError deep in the training
loop and ``--lr inf`` trained into NaN. argparse turns the ValueError raised here into
``rwref ...: error: argument --checkpoint-every: must be an integer >= 1, got '0'`` and
exit status 2.
"""

from __future__ import annotations

import argparse
import math

__all__ = ["positive_int", "nonneg_int", "positive_float", "nonneg_float", "unit_float", "port",
           "add_training_arguments"]


def _int(text: str, low: int, what: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
    return value


def _float(text: str, ok, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
    if not math.isfinite(value) or not ok(value):
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    return _int(text, 1, "an integer >= 1")


def nonneg_int(text: str) -> int:
    return _int(text, 0, "an integer >= 0")


def positive_float(text: str) -> float:
    return _float(text, lambda v: v > 0, "a finite number > 0")


def nonneg_float(text: str) -> float:
    return _float(text, lambda v: v >= 0, "a finite number >= 0")


def unit_float(text: str) -> float:
    return _float(text, lambda v: 0 <= v <= 1, "a number in [0, 1]")


def port(text: str) -> int:
    value = _int(text, 1, "a port number in 1..65535")
    if value > 65535:
        raise argparse.ArgumentTypeError(f"must be a port number in 1..65535, got {text!r}")
    return value


def add_training_arguments(parser, *, data_help: str, out_help: str,
                           batch_help: str | None = None) -> None:
    """The options every ``rwref train`` command shares, spelled once.

    --data, --preset, --out, --steps (default: the preset's), --seed, --lr (default: the
    preset's) and, when ``batch_help`` names the unit, --batch (default: the preset's).
    """
    from .config import PRESETS

    parser.add_argument("--data", required=True, help=data_help)
    parser.add_argument("--preset", default="tiny", choices=sorted(PRESETS))
    parser.add_argument("--out", required=True, help=out_help)
    parser.add_argument("--steps", type=positive_int, default=None,
                        help="total steps (default: the preset's)")
    parser.add_argument("--seed", type=nonneg_int, default=0)
    if batch_help is not None:
        parser.add_argument("--batch", type=positive_int, default=None,
                            help=f"{batch_help} per step (default: the preset's)")
    parser.add_argument("--lr", type=positive_float, default=None,
                        help="peak learning rate (default: the preset's)")
