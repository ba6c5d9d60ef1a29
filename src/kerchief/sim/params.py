"""Simulator parameters and the octagonal-star topology, in one frozen, validated object.

Defaults are DESIGN.md's reference scene (the parameter set that is known to unfold):
8 particles at the sector centroids of a 0.55 m star, edge springs i<->i+1 plus
"bending" springs i<->i+2 (an extension of the paper's network, switchable), 8 tethers
from the contact point, anisotropic stiffness k_s (tension) / k_c (compression), axial
damping c, velocity damping xi = exp(-gamma h) per sub-step, h = 1/1200 s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from functools import cached_property, lru_cache

import numpy as np

from kerchief.errors import ConfigError

N_PARTICLES = 8
DAMPING_MODES = ("per_time", "per_substep")
REST_FOLLOW_MODES = ("radius", "initial", "center")
INITIAL_STATES = ("drape", "flat")


def _unit(name: str, vec: tuple[float, float, float]) -> np.ndarray:
    arr = np.asarray(vec, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.linalg.norm(arr) < 1e-12:
        raise ConfigError(f"sim parameter {name}={vec!r} must be a finite non-zero 3-vector")
    return arr / np.linalg.norm(arr)


@dataclass(frozen=True)
class SimParams:
    """Every physical constant and modelling switch of the particle-spring handkerchief."""

    tip_radius_m: float = 0.275  # star tip radius (0.55 m tip to tip)
    particle_mass_kg: float = 0.005
    k_tension_n_m: float = 1000.0  # k_s
    k_compression_n_m: float = 10.0  # k_c
    spring_damping_n_s_m: float = 0.2  # c, axial
    gravity_m_s2: float = 9.81  # along -world z
    substep_s: float = 1.0 / 1200.0  # h
    damping_mode: str = "per_time"  # "per_time": xi = exp(-gamma h); "per_substep": xi as given
    gamma_per_s: float = 1.0
    xi_per_substep: float = 0.999
    bending_springs: bool = True  # i<->i+2 springs (not in the paper's text)
    rest_follow: str = "radius"  # tether rest lengths: contact at e = R(t) | R(0) | centre
    collisions: bool = False
    restitution: float = 0.2  # epsilon
    momentum_loss: float = 0.3  # eta, fraction of tangential relative velocity removed
    initial_state: str = "drape"  # "drape": hang and settle first; "flat": start flat
    settle_s: float = 3.0
    initial_jitter_m: float = 0.001  # Gaussian noise on the flat start (seeded)
    noise: bool = False  # stochastic damping factor + OU jitter of the contact
    damping_noise_per_sqrt_s: float = 0.05  # xi_rand = exp(sigma sqrt(h) N(0,1)) per sub-step
    contact_jitter_m: float = 0.002  # OU sigma
    contact_jitter_tau_s: float = 0.05  # OU correlation time
    spin_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    plane_x: tuple[float, float, float] = (1.0, 0.0, 0.0)  # material x axis at rest

    def __post_init__(self) -> None:
        positive = (
            "tip_radius_m",
            "particle_mass_kg",
            "k_tension_n_m",
            "substep_s",
            "contact_jitter_tau_s",
        )
        non_negative = (
            "k_compression_n_m",
            "spring_damping_n_s_m",
            "gravity_m_s2",
            "gamma_per_s",
            "settle_s",
            "initial_jitter_m",
            "damping_noise_per_sqrt_s",
            "contact_jitter_m",
        )
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type in ("float",) and (
                isinstance(value, bool) or not isinstance(value, (int, float))
            ):
                raise ConfigError(f"sim parameter {f.name} must be a number, got {value!r}")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"sim parameter {name}={value!r} must be finite and > 0")
        for name in non_negative:
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"sim parameter {name}={value!r} must be finite and >= 0")
        for name in ("restitution", "momentum_loss"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 1.0):
                raise ConfigError(f"sim parameter {name}={value!r} must be in [0, 1]")
        if not (math.isfinite(self.xi_per_substep) and 0.0 < self.xi_per_substep <= 1.0):
            raise ConfigError(
                f"sim parameter xi_per_substep={self.xi_per_substep!r} must be in (0, 1]"
            )
        if self.k_compression_n_m > self.k_tension_n_m:
            raise ConfigError(
                f"sim parameter k_compression_n_m={self.k_compression_n_m} exceeds "
                f"k_tension_n_m={self.k_tension_n_m}: cloth resists stretching more than folding"
            )
        for name, allowed in (
            ("damping_mode", DAMPING_MODES),
            ("rest_follow", REST_FOLLOW_MODES),
            ("initial_state", INITIAL_STATES),
        ):
            if getattr(self, name) not in allowed:
                raise ConfigError(
                    f"sim parameter {name}={getattr(self, name)!r}; choose one of {', '.join(allowed)}"
                )
        axis = _unit("spin_axis", self.spin_axis)
        px = _unit("plane_x", self.plane_x)
        if abs(float(axis @ px)) > 1e-6:
            raise ConfigError("sim parameter plane_x must be orthogonal to spin_axis")
        bound = self.stable_substep_bound_s
        if self.substep_s > bound:
            raise ConfigError(
                f"sim parameter substep_s={self.substep_s:.6g} s is unstable for these springs: "
                f"the estimated stable bound is {bound:.6g} s (k_tension_n_m={self.k_tension_n_m}, "
                f"particle_mass_kg={self.particle_mass_kg})"
            )

    # ---- geometry -------------------------------------------------------------------------
    @cached_property
    def centroid_radius_m(self) -> float:
        """Radius r_c of the 8 sector centroids (quadrilateral: centre, inner, tip, inner)."""
        rt = self.tip_radius_m
        r_in = (rt * math.sqrt(2.0) / 2.0) / math.cos(math.pi / 8.0)
        a = math.pi / 8.0
        pts = np.array(
            [[0.0, 0.0], [r_in * math.cos(-a), r_in * math.sin(-a)], [rt, 0.0],
             [r_in * math.cos(a), r_in * math.sin(a)]]
        )  # fmt: skip
        x, y = pts[:, 0], pts[:, 1]
        xn, yn = np.roll(x, -1), np.roll(y, -1)
        cross = x * yn - xn * y
        area = cross.sum() / 2.0
        return float(((x + xn) * cross).sum() / (6.0 * area))

    @cached_property
    def material_xy_m(self) -> np.ndarray:
        """Flat (material) coordinates of the particles, shape (8, 2), centre at the origin."""
        theta = np.arange(N_PARTICLES) * (2.0 * math.pi / N_PARTICLES)
        return self.centroid_radius_m * np.stack([np.cos(theta), np.sin(theta)], axis=1)

    @cached_property
    def unfolded_area_m2(self) -> float:
        """Area of the octagon through the 8 centroids, 2 sqrt(2) r_c^2."""
        return 2.0 * math.sqrt(2.0) * self.centroid_radius_m**2

    @cached_property
    def springs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Spring end indices i, j and rest lengths; bending springs always listed last."""
        idx = np.arange(N_PARTICLES)
        pairs_i = [idx]
        pairs_j = [(idx + 1) % N_PARTICLES]
        if self.bending_springs:
            pairs_i.append(idx)
            pairs_j.append((idx + 2) % N_PARTICLES)
        si = np.concatenate(pairs_i).astype(np.int64)
        sj = np.concatenate(pairs_j).astype(np.int64)
        xy = self.material_xy_m
        rest = np.linalg.norm(xy[sj] - xy[si], axis=1)
        return si, sj, rest

    @property
    def edges(self) -> np.ndarray:
        """Spring edge list (n_springs, 2) for drawing; tethers join the contact to every particle."""
        si, sj, _ = self.springs
        return np.stack([si, sj], axis=1)

    @cached_property
    def triangles(self) -> np.ndarray:
        """Collision triangles (contact, i, i+1), with -1 standing for the contact point."""
        idx = np.arange(N_PARTICLES)
        return np.stack([np.full(N_PARTICLES, -1), idx, (idx + 1) % N_PARTICLES], axis=1)

    @cached_property
    def basis(self) -> np.ndarray:
        """Rows e1 (plane x), e2 (plane y), n (spin axis) of the rotation-plane frame."""
        n = _unit("spin_axis", self.spin_axis)
        e1 = _unit("plane_x", self.plane_x)
        e2 = np.cross(n, e1)
        return np.stack([e1, e2, n])

    @property
    def gravity_vec_m_s2(self) -> np.ndarray:
        return np.array([0.0, 0.0, -self.gravity_m_s2])

    def velocity_factor(self, substep_s: float | None = None) -> float:
        """Deterministic velocity damping factor xi applied once per sub-step."""
        h = self.substep_s if substep_s is None else substep_s
        if self.damping_mode == "per_time":
            return math.exp(-self.gamma_per_s * h)
        return self.xi_per_substep

    # ---- stability --------------------------------------------------------------------------
    @cached_property
    def stable_substep_bound_s(self) -> float:
        """Largest stable semi-implicit Euler step of the linearised network (all in tension).

        Linearised at the flat rest state with the contact at the centre, every spring at k_s;
        mode with stiffness eigenvalue w^2 and axial damping ratio z = c w / (2 k_s) is stable
        for h w < 2 (sqrt(1 + z^2) - z). Stretch under spin stiffens little for these springs.
        """
        return _stable_bound(
            self.centroid_radius_m, self.bending_springs, self.k_tension_n_m,
            self.particle_mass_kg, self.spring_damping_n_s_m,
        )  # fmt: skip

    # ---- convenience ------------------------------------------------------------------------
    def with_(self, **changes: object) -> SimParams:
        """A copy with some fields changed (validated again); unknown names are refused."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise ConfigError(
                f"unknown sim parameter {unknown[0]!r}; known: {', '.join(sorted(known))}"
            )
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return asdict(self)


@lru_cache(maxsize=4096)
def _stable_bound(r_c: float, bending: bool, ks: float, mass: float, c: float) -> float:
    """:attr:`SimParams.stable_substep_bound_s` (cached: fits build many parameter sets)."""
    n = N_PARTICLES
    theta = np.arange(n) * (2.0 * math.pi / n)
    xy3 = np.zeros((n, 3))
    xy3[:, 0], xy3[:, 1] = r_c * np.cos(theta), r_c * np.sin(theta)
    idx = np.arange(n)
    si = [idx] + ([idx] if bending else [])
    sj = [(idx + 1) % n] + ([(idx + 2) % n] if bending else [])
    k_mat = np.zeros((3 * n, 3 * n))
    for a, b in zip(np.concatenate(si), np.concatenate(sj), strict=True):
        u = xy3[b] - xy3[a]
        uu = np.outer(u, u) / (u @ u)
        for p, q, s in ((a, a, 1), (b, b, 1), (a, b, -1), (b, a, -1)):
            k_mat[3 * p : 3 * p + 3, 3 * q : 3 * q + 3] += s * ks * uu
    for a in range(n):  # tethers to a fixed contact at the centre
        u = xy3[a]
        k_mat[3 * a : 3 * a + 3, 3 * a : 3 * a + 3] += ks * np.outer(u, u) / (u @ u)
    w2 = np.linalg.eigvalsh(k_mat / mass)
    w = np.sqrt(np.clip(w2, 0.0, None))
    w = w[w > 1e-9]
    z = c * w / (2.0 * ks)
    return float(np.min(2.0 * (np.sqrt(1.0 + z**2) - z) / w))


def parse_param_value(params: SimParams, name: str, text: str) -> object:
    """Turn a command-line string into the type of field ``name`` (for --param / --grid)."""
    types = {f.name: f.type for f in fields(SimParams)}
    if name not in types:
        raise ConfigError(f"unknown sim parameter {name!r}; known: {', '.join(sorted(types))}")
    kind = types[name]
    if kind == "bool":
        low = text.strip().lower()
        if low in ("1", "true", "on", "yes"):
            return True
        if low in ("0", "false", "off", "no"):
            return False
        raise ConfigError(f"sim parameter {name} takes on/off, got {text!r}")
    if kind == "str":
        return text
    if kind == "float":
        try:
            return float(text)
        except ValueError:
            raise ConfigError(f"sim parameter {name} must be a number, got {text!r}") from None
    raise ConfigError(f"sim parameter {name} cannot be set from the command line")


def build_params(
    overrides: Mapping[str, str] | None = None, base: SimParams | None = None
) -> SimParams:
    """SimParams from command-line strings (validated; unknown names refused)."""
    base = base or SimParams()
    values = {k: parse_param_value(base, k, v) for k, v in (overrides or {}).items()}
    return base.with_(**values)
