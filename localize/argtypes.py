"""argparse value types: a bad command-line number is a usage error that names the option (exit 2),
not a traceback from deep inside the run."""

from __future__ import annotations

import argparse
import math


def _number(text: str, kind):
    try:
        v = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"got {text!r}, expected a{'n integer' if kind is int else ' number'}") from None
    if kind is float and not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"got {text!r}, expected a finite number")
    return v


def positive_int(text: str) -> int:
    v = _number(text, int)
    if v < 1:
        raise argparse.ArgumentTypeError(f"got {text!r}, expected a positive integer")
    return v


def nonneg_int(text: str) -> int:
    v = _number(text, int)
    if v < 0:
        raise argparse.ArgumentTypeError(f"got {text!r}, expected an integer >= 0")
    return v


def positive_float(text: str) -> float:
    v = _number(text, float)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"got {text!r}, expected a number > 0")
    return v


def nonneg_float(text: str) -> float:
    v = _number(text, float)
    if v < 0:
        raise argparse.ArgumentTypeError(f"got {text!r}, expected a number >= 0")
    return v


def between(lo: float, hi: float, closed: bool = False):
    """A number in (lo, hi), or [lo, hi] with ``closed``."""
    def parse(text: str) -> float:
        v = _number(text, float)
        if not (lo <= v <= hi if closed else lo < v < hi):
            raise argparse.ArgumentTypeError(f"got {text!r}, expected a number in {'[' if closed else '('}{lo:g}, "
                                             f"{hi:g}{']' if closed else ')'}")
        return v
    parse.__name__ = "number"  # argparse names the type in some messages
    return parse
