"""The search space of ``kerchief sim fit``: which SimParams fields, over which ranges."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields

from kerchief.errors import ConfigError
from kerchief.sim import SimParams

# default search ranges of the usual fields (others: a factor 4 either side of the default)
DEFAULT_RANGES = {
    "gamma_per_s": (0.2, 5.0),
    "k_tension_n_m": (200.0, 3000.0),
    "k_compression_n_m": (1.0, 100.0),
    "spring_damping_n_s_m": (0.02, 2.0),
    "tip_radius_m": (0.2, 0.35),
    "damping_noise_per_sqrt_s": (0.0, 0.5),
}


@dataclass(frozen=True)
class ParamSpec:
    """One fitted field and its search range (log-scaled when both ends are > 0)."""

    name: str
    lo: float
    hi: float

    @property
    def log(self) -> bool:
        return self.lo > 0

    def value(self, u: float) -> float:
        u = min(max(float(u), 0.0), 1.0)
        if self.log:
            return float(math.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo))))
        return float(self.lo + u * (self.hi - self.lo))

    def scaled(self, value: float) -> float:
        if self.log:
            return (math.log(value) - math.log(self.lo)) / (math.log(self.hi) - math.log(self.lo))
        return (value - self.lo) / (self.hi - self.lo)


def parse_param_specs(text: str | Sequence[str], base: SimParams | None = None) -> list[ParamSpec]:
    """``"gamma_per_s=0.5:4,k_tension_n_m"`` -> specs; unknown, non-numeric, empty or
    unstable ranges are refused by name."""
    base = base or SimParams()
    items = [text] if isinstance(text, str) else list(text)
    parts = [p.strip() for item in items for p in item.split(",") if p.strip()]
    if not parts:
        raise ConfigError("--fit-param needs at least one NAME[=LO:HI]")
    kinds = {f.name: f.type for f in fields(SimParams)}
    specs: list[ParamSpec] = []
    for part in parts:
        name, sep, rng = part.partition("=")
        name = name.strip()
        if name not in kinds:
            raise ConfigError(f"unknown sim parameter {name!r}; known: {', '.join(sorted(kinds))}")
        if kinds[name] != "float":
            raise ConfigError(f"sim parameter {name} is not a number and cannot be fitted")
        if sep:
            lo_s, colon, hi_s = rng.partition(":")
            try:
                lo, hi = float(lo_s), float(hi_s)
            except ValueError:
                lo = hi = math.nan
            if not colon or not (math.isfinite(lo) and math.isfinite(hi)):
                raise ConfigError(f"--fit-param {part!r}: the range must be LO:HI numbers")
        else:
            default = float(getattr(base, name))
            lo, hi = DEFAULT_RANGES.get(name, (default / 4.0, default * 4.0))
        if not lo < hi:
            raise ConfigError(f"--fit-param {name}: LO must be below HI, got {lo}:{hi}")
        for end in (lo, hi):
            try:
                base.with_(**{name: end})
            except ConfigError as exc:
                raise ConfigError(
                    f"--fit-param {name}: the range end {end} is refused: {exc}"
                ) from None
        if any(s.name == name for s in specs):
            raise ConfigError(f"--fit-param names {name} twice")
        specs.append(ParamSpec(name, lo, hi))
    return specs
