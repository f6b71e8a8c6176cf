"""Argument types and shared help texts of the command line (``type=`` callables for :mod:`argparse`).

Used by :mod:`kitempfc.cli` and by the modules that add the options of their own command
(``kitempfc campaign``, ``kitempfc report``, ...); re-exported by :mod:`kitempfc.cli`.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

__all__ = ["MAX_DURATION_S", "OVERWRITE_HELP", "duration_arg", "int_arg", "positive_float_arg"]

#: Upper bound of ``--duration`` [s]: the simulator preallocates its logs for the whole run
#: (a few hundred bytes per step), so the bound keeps a run within memory and within hours.
MAX_DURATION_S = 1e5
#: Help of the ``--overwrite`` option of the commands writing results.
OVERWRITE_HELP = "replace the results of an earlier command in the output directory (refused without this option)"


def _float(text: str, rule: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {rule}; got {text!r}, not a number") from None


def duration_arg(text: str) -> float:
    """``type=`` of a duration option: a finite number of seconds, ``0 < S <= MAX_DURATION_S``."""
    rule = f"a finite number of seconds, 0 < S <= {MAX_DURATION_S:g}"
    value = _float(text, rule)
    if not (math.isfinite(value) and 0 < value <= MAX_DURATION_S):
        raise argparse.ArgumentTypeError(f"must be {rule}; got {text!r}")
    return value


def positive_float_arg(text: str) -> float:
    """``type=`` of an option taking a finite number > 0."""
    rule = "a finite number > 0"
    value = _float(text, rule)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be {rule}; got {text!r}")
    return value


def int_arg(low: int, high: int) -> Callable[[str], int]:
    """``type=`` of an option taking a whole number ``low <= n <= high``."""
    rule = f"a whole number, {low} <= n <= {high}"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {rule}; got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be {rule}; got {text!r}")
        return value

    return parse
