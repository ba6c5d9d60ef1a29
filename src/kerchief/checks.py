"""Checks of values that several commands take, each written once."""

from __future__ import annotations

import math

from kerchief.errors import ConfigError


def check_duration_s(value: float | None, max_s: float = math.inf) -> None:
    """``--duration-s``: a finite number of seconds > 0 (at most ``max_s``); None passes."""
    if value is None:
        return
    if isinstance(value, bool) or not (math.isfinite(value) and 0 < value <= max_s):
        bound = "" if math.isinf(max_s) else f" and at most {max_s:g}"
        raise ConfigError(f"--duration-s must be > 0{bound} seconds, got {value}")
