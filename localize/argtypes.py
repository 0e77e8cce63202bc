"""argparse value types: a bad command-line number is a usage error that names the option (exit 2),
not a traceback from deep inside the run."""

from __future__ import annotations

import argparse
import math
from typing import Callable


def _number(text: str, kind):
    try:
        v = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"got {text!r}, expected a{'n integer' if kind is int else ' number'}") from None
    if kind is float and not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"got {text!r}, expected a finite number")
    return v


def _checked(kind, ok: Callable[[float], bool], expected: str):
    """An argparse type: ``text`` parsed as ``kind``, refused unless ``ok`` (the message says ``expected``)."""
    def parse(text: str):
        v = _number(text, kind)
        if not ok(v):
            raise argparse.ArgumentTypeError(f"got {text!r}, expected {expected}")
        return v
    parse.__name__ = kind.__name__  # argparse names the type in some messages
    return parse


def out_path(text: str):
    """An argparse type for an output path: an empty string is refused (Path("") is the current folder,
    where the outputs would land unasked)."""
    from pathlib import Path

    if not text.strip():
        raise argparse.ArgumentTypeError("got an empty path, expected where to write (use . for the current folder)")
    return Path(text)


out_path.__name__ = "path"

positive_int = _checked(int, lambda v: v >= 1, "a positive integer")
nonneg_int = _checked(int, lambda v: v >= 0, "an integer >= 0")
positive_float = _checked(float, lambda v: v > 0, "a number > 0")
nonneg_float = _checked(float, lambda v: v >= 0, "a number >= 0")


def int_at_least(lo: int, why: str = ""):
    """An argparse type: an integer >= ``lo`` (``why`` says what needs it)."""
    return _checked(int, lambda v: v >= lo, f"an integer >= {lo}" + (f" ({why})" if why else ""))


def between(lo: float, hi: float, closed: bool = False):
    """A number in (lo, hi), or [lo, hi] with ``closed``."""
    ok = (lambda v: lo <= v <= hi) if closed else (lambda v: lo < v < hi)
    return _checked(float, ok, f"a number in {'[' if closed else '('}{lo:g}, {hi:g}{']' if closed else ')'}")


def numbers(lo: int, hi: int, what: str):
    """An argparse type: ``lo`` to ``hi`` comma-separated finite numbers (``what`` names them), as a list."""
    def parse(text: str) -> list[float]:
        parts = [t.strip() for t in text.split(",")]
        try:
            vals = [float(t) for t in parts]
        except ValueError:
            vals = None
        if vals is None or not lo <= len(vals) <= hi or not all(math.isfinite(v) for v in vals):
            raise argparse.ArgumentTypeError(f"got {text!r}, expected {what}")
        return vals
    parse.__name__ = "numbers"
    return parse
