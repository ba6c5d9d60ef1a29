"""argparse types for numeric options: finite, and bounded to what makes sense.

``type=float`` takes ``nan``, ``inf`` and ``1e9`` as readily as ``10``; a seed of -1 or a
port of 70000 pass ``type=int``. These types refuse them while parsing, so a bad number is
one line on stderr (exit 2) before anything is opened, written or allocated.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

MAX_SEED = 2**31 - 1  # what numpy's and torch's generators take alike
DAY_S = 86_400.0


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """An integer in ``lo..hi``."""

    def parse(text: str) -> int:
        try:
            value = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be an integer in {lo}..{hi}, got {value}")
        return value

    parse.__name__ = f"integer in {lo}..{hi}"
    return parse


def float_in(
    lo: float, hi: float, *, lo_open: bool = False, allow_inf: bool = False
) -> Callable[[str], float]:
    """A number in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``); never NaN, infinite only with
    ``allow_inf`` (then ``hi`` may be ``inf``)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if math.isnan(value) or (math.isinf(value) and not allow_inf):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        low_ok = value > lo if lo_open else value >= lo
        if not (low_ok and value <= hi):
            left = "(" if lo_open else "["
            raise argparse.ArgumentTypeError(f"must be in {left}{lo:g}, {hi:g}], got {value:g}")
        return value

    parse.__name__ = "number"
    return parse


def duration_s(max_s: float) -> Callable[[str], float]:
    """``--duration-s``: seconds, finite, > 0 and at most ``max_s`` — the rule of
    :func:`kerchief.checks.check_duration_s`, which API calls meet too."""
    from kerchief.checks import check_duration_s
    from kerchief.errors import ConfigError

    def parse(text: str) -> float:
        try:
            value = float(text)
            check_duration_s(value, max_s)
        except ValueError as exc:  # ConfigError is one
            message = str(exc) if isinstance(exc, ConfigError) else f"got {text!r}"
            raise argparse.ArgumentTypeError(
                message.removeprefix("--duration-s ")
                if "--duration-s" in message
                else f"must be a number of seconds, {message}"
            ) from None
        return value

    parse.__name__ = "seconds"
    return parse


SEED = int_in(0, MAX_SEED)
PORT = int_in(1, 65535)
COUNT = int_in(0, 100_000)  # noisy rollouts, seeds per point
RATE_HZ = float_in(0.0, 100_000.0, lo_open=True)
LENGTH_MM = float_in(0.0, 10_000.0, lo_open=True)
ANGLE_DEG = float_in(-3600.0, 3600.0)
