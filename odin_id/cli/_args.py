"""argparse types shared by the commands: numbers checked against their range when the command line is
parsed, before any work.

    p.add_argument("--rate", type=number(0, 1000, low_open=True, unit="Hz"))     # 0 < HZ <= 1000
    p.add_argument("--video-start", type=finite_float)                          # any finite number
    p.add_argument("--parallel", type=whole(1, 64))                              # 1 <= N <= 64

A value out of range (or NaN, inf, not a number) ends the command with argparse's usage line and one line
``odin CMD: error: argument --rate: must be a number in (0, 1000] Hz, got 1e6`` (exit status 2).
"""

from __future__ import annotations

import argparse
import math

__all__ = ["finite_float", "number", "whole", "pose", "SEED_MAX"]

SEED_MAX = 2**32 - 1
"""Largest random seed (NumPy's seeds are 32-bit unsigned integers in the generators the toolkit seeds)."""


def finite_float(text):
    """A finite float (NaN and infinities refused)."""
    return number()(text)


def _interval(lo, hi, low_open, high_open, unit):
    left = "(" if low_open else "["
    right = ")" if high_open else "]"
    lo_t = "-inf" if lo is None else f"{lo}" if isinstance(lo, int) else f"{lo:g}"
    hi_t = "inf" if hi is None else f"{hi}" if isinstance(hi, int) else f"{hi:g}"
    return f"{left}{lo_t}, {hi_t}{right}" + (f" {unit}" if unit else "")


def number(lo=None, hi=None, *, low_open=False, high_open=False, unit=""):
    """An argparse type: a finite float in [lo, hi] (``low_open`` / ``high_open``: excluding the end).

    Parameters
    ----------
    lo, hi : float, optional
        The range's ends (None: unbounded on that side).
    low_open, high_open : bool, default False
        Exclude `lo` / `hi` themselves.
    unit : str
        For the message.
    """
    what = (
        "a number"
        if lo is None and hi is None
        else f"a number in {_interval(lo, hi, low_open, high_open, unit)}"
    )

    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        below = lo is not None and (v <= lo if low_open else v < lo)
        above = hi is not None and (v >= hi if high_open else v > hi)
        if below or above:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text}")
        return v

    parse.__name__ = "number"
    return parse


def whole(lo=None, hi=None, *, unit=""):
    """An argparse type: an integer in [lo, hi] (None: unbounded on that side)."""
    what = f"a whole number in {_interval(lo, hi, False, False, unit)}"

    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text}")
        return v

    parse.__name__ = "whole"
    return parse


def pose(text):
    """argparse type of a start pose ``X,Y,Z,YAW`` (m, m, m, rad): four finite numbers."""
    try:
        v = [float(s) for s in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 4 or not all(math.isfinite(x) for x in v):
        raise argparse.ArgumentTypeError(f"start pose must be X,Y,Z,YAW (m, m, m, rad), got {text!r}")
    return tuple(v)
