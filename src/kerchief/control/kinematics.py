"""Wrist kinematics: joint space (alpha, beta) <-> Cartesian, tendons, motors, encoders.

The wrist is a sphere rolling-contact joint (paper, "Kinematics Modeling"): ``alpha`` picks
the bending plane (rotation about the base z axis), ``beta`` is the total bend inside it,
split evenly over the two rolling contacts. Everything here is vectorised: scalars or
arrays broadcast, angles in radians, lengths in metres, motor positions in revolutions.

The paper's printed closed-form matrix has typos (DESIGN.md, errata); we compute the
product ``Rz(a) Ry(b/2) Tz(D) Ry(b/2) Rz(-a)`` itself and its exact closed form.
"""

from __future__ import annotations

import math

import numpy as np

from kerchief.errors import ConfigError
from kerchief.types import WristGeometry

TWO_PI = 2.0 * math.pi
# The encoder model projects the end axis onto two orthogonal planes; at a 90 degree bend
# that projection is singular, so the encoder inverse is defined on [0, 90) degrees.
ENCODER_BETA_MAX_RAD = math.radians(89.9)


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)


def rot_y(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]], dtype=float)


def trans_z(d_m: float) -> np.ndarray:
    h = np.eye(4)
    h[2, 3] = d_m
    return h


def forward_kinematics_product(alpha_rad: float, beta_rad: float, d_m: float) -> np.ndarray:
    """The paper's definition, multiplied out literally (the reference for tests)."""
    return (
        rot_z(alpha_rad)
        @ rot_y(beta_rad / 2)
        @ trans_z(d_m)
        @ rot_y(beta_rad / 2)
        @ rot_z(-alpha_rad)
    )


def forward_kinematics(alpha_rad, beta_rad, d_m) -> np.ndarray:
    """Base-to-end homogeneous transform, shape (..., 4, 4), exact closed form of the product.

    Rotation = Rz(a) Ry(b) Rz(-a); translation = D (cos a sin(b/2), sin a sin(b/2), cos(b/2)).
    """
    a, b, d = np.broadcast_arrays(
        np.asarray(alpha_rad, float), np.asarray(beta_rad, float), np.asarray(d_m, float)
    )
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    s2 = np.sin(b / 2) ** 2  # 1 - cos b = 2 sin^2(b/2)
    h = np.zeros(a.shape + (4, 4))
    h[..., 0, 0] = 1 - 2 * ca**2 * s2
    h[..., 0, 1] = -2 * sa * ca * s2  # = -S(2a) S^2(b/2): the paper prints a factor 2 too many
    h[..., 0, 2] = ca * sb
    h[..., 1, 0] = -2 * sa * ca * s2
    h[..., 1, 1] = 1 - 2 * sa**2 * s2
    h[..., 1, 2] = sa * sb
    h[..., 2, 0] = -ca * sb
    h[..., 2, 1] = -sa * sb
    h[..., 2, 2] = cb
    h[..., 0, 3] = d * ca * np.sin(b / 2)
    h[..., 1, 3] = d * sa * np.sin(b / 2)
    h[..., 2, 3] = d * np.cos(b / 2)  # the paper prints D cos(b)
    h[..., 3, 3] = 1.0
    return h


def fingertip_position_m(alpha_rad, beta_rad, geometry: WristGeometry | None = None) -> np.ndarray:
    """Fingertip in the base frame, shape (..., 3): end frame origin + offset L along its z."""
    g = geometry or WristGeometry()
    a, b = np.broadcast_arrays(np.asarray(alpha_rad, float), np.asarray(beta_rad, float))
    radial = g.d_m * np.sin(b / 2) + g.fingertip_offset_m * np.sin(b)
    z = g.d_m * np.cos(b / 2) + g.fingertip_offset_m * np.cos(b)
    return np.stack([radial * np.cos(a), radial * np.sin(a), z], axis=-1)


def fingertip_radius_m(beta_rad, geometry: WristGeometry | None = None) -> np.ndarray:
    """Distance of the fingertip from the spin (base z) axis: D sin(b/2) + L sin(b)."""
    g = geometry or WristGeometry()
    b = np.asarray(beta_rad, float)
    return g.d_m * np.sin(b / 2) + g.fingertip_offset_m * np.sin(b)


def beta_for_fingertip_radius(
    radius_m, geometry: WristGeometry | None = None, beta_max_rad: float = math.pi / 2
) -> np.ndarray:
    """Invert :func:`fingertip_radius_m` on [0, beta_max]; unreachable radii raise.

    The radius is increasing and concave in beta on [0, 90 deg], so Newton's method from
    beta = 0 approaches the root monotonically from below and never overshoots.
    """
    g = geometry or WristGeometry()
    if not (0.0 < beta_max_rad <= math.pi / 2):
        raise ConfigError(f"beta_max_rad must be in (0, pi/2], got {beta_max_rad}")
    r = np.asarray(radius_m, float)
    r_max = float(fingertip_radius_m(beta_max_rad, g))
    if not np.all(np.isfinite(r)) or np.any(r < 0) or np.any(r > r_max * (1 + 1e-12)):
        bad = r[~(np.isfinite(r) & (r >= 0) & (r <= r_max * (1 + 1e-12)))].ravel()[0]
        raise ConfigError(
            f"fingertip radius {bad!r} m is outside the reachable [0, {r_max:.4f}] m "
            f"(beta_max {math.degrees(beta_max_rad):.1f} deg)"
        )
    if r.ndim == 0:  # the controller's per-cycle call: plain floats are ~10x faster
        target, bs = float(r), 0.0
        for _ in range(30):
            f = g.d_m * math.sin(bs / 2) + g.fingertip_offset_m * math.sin(bs) - target
            step = f / (0.5 * g.d_m * math.cos(bs / 2) + g.fingertip_offset_m * math.cos(bs))
            bs = min(bs - step, beta_max_rad)
            if abs(step) < 1e-13:
                break
        return np.asarray(bs)
    b = np.zeros_like(r)
    for _ in range(30):
        f = g.d_m * np.sin(b / 2) + g.fingertip_offset_m * np.sin(b) - r
        df = 0.5 * g.d_m * np.cos(b / 2) + g.fingertip_offset_m * np.cos(b)
        step = f / df
        b = np.minimum(b - step, beta_max_rad)
        if np.all(np.abs(step) < 1e-13):
            break
    return b


def tendon_displacements_m(alpha_rad, beta_rad, geometry: WristGeometry | None = None):
    """(l_r, l_p) = w sin(theta - a) sin b, w cos(theta - a) sin b (paper eq. for tendons)."""
    g = geometry or WristGeometry()
    a = np.asarray(alpha_rad, float)
    sb = np.sin(np.asarray(beta_rad, float))
    return g.w_m * np.sin(g.theta_rad - a) * sb, g.w_m * np.cos(g.theta_rad - a) * sb


def joint_angles_from_tendons(
    l_r_m, l_p_m, geometry: WristGeometry | None = None, strict: bool = True
):
    """Inverse of :func:`tendon_displacements_m` with beta in [0, 90 deg], alpha in (-pi, pi].

    At beta = 0 the bending plane is undefined; alpha is then reported as theta (any alpha
    is correct there). Displacements no joint angle produces (sqrt(l_r^2 + l_p^2) > w) raise,
    or give NaN with ``strict=False`` (for decoding logs of unknown origin).
    """
    g = geometry or WristGeometry()
    l_r = np.asarray(l_r_m, float)
    l_p = np.asarray(l_p_m, float)
    sin_b = np.hypot(l_r, l_p) / g.w_m
    if not strict:
        bad = sin_b > 1 + 1e-9
        beta = np.where(bad, np.nan, np.arcsin(np.clip(sin_b, 0.0, 1.0)))
        alpha = np.where(bad, np.nan, wrap_angle_rad(g.theta_rad - np.arctan2(l_r, l_p)))
        return alpha, beta
    if np.any(sin_b > 1 + 1e-9):
        raise ConfigError(
            f"tendon displacements {float(np.max(sin_b * g.w_m)) * 1e3:.3f} mm exceed the "
            f"tunnel width w = {g.w_m * 1e3:.3f} mm: no joint angle gives them"
        )
    beta = np.arcsin(np.clip(sin_b, 0.0, 1.0))
    alpha = wrap_angle_rad(g.theta_rad - np.arctan2(l_r, l_p))
    return alpha, beta


def wrap_angle_rad(angle_rad):
    """Wrap to (-pi, pi]."""
    a = np.asarray(angle_rad, float)
    return np.pi - np.mod(np.pi - a, TWO_PI)


def motor_revolutions(tendon_m, geometry: WristGeometry | None = None):
    """Motor angle in revolutions for a tendon displacement (displacement / spool radius)."""
    g = geometry or WristGeometry()
    return np.asarray(tendon_m, float) / (TWO_PI * g.spool_radius_m)


def tendon_from_motor_revolutions(revolutions, geometry: WristGeometry | None = None):
    g = geometry or WristGeometry()
    return np.asarray(revolutions, float) * TWO_PI * g.spool_radius_m


def motor_revolutions_from_joints(alpha_rad, beta_rad, geometry: WristGeometry | None = None):
    """(motor_1, motor_2) revolutions from the straight pose: motor 1 pulls l_r, motor 2 l_p."""
    l_r, l_p = tendon_displacements_m(alpha_rad, beta_rad, geometry)
    return motor_revolutions(l_r, geometry), motor_revolutions(l_p, geometry)


def joints_from_motor_revolutions(motor_1_rev, motor_2_rev, geometry: WristGeometry | None = None):
    return joint_angles_from_tendons(
        tendon_from_motor_revolutions(motor_1_rev, geometry),
        tendon_from_motor_revolutions(motor_2_rev, geometry),
        geometry,
    )


def encoder_angles_rad(alpha_rad, beta_rad):
    """The two decoupled subchain encoders: the end axis projected on the xz and yz planes.

    Each orthogonal anti-parallelogram subchain bends only in its own plane, so its encoder
    reads the angle of the end frame's z axis within that plane:
    q1 = atan2(cos a sin b, cos b), q2 = atan2(sin a sin b, cos b).
    """
    a = np.asarray(alpha_rad, float)
    b = np.asarray(beta_rad, float)
    return np.arctan2(np.cos(a) * np.sin(b), np.cos(b)), np.arctan2(
        np.sin(a) * np.sin(b), np.cos(b)
    )


def joints_from_encoder_angles(q1_rad, q2_rad):
    """Inverse of :func:`encoder_angles_rad` for beta in [0, 90 deg): (alpha, beta)."""
    q1 = np.asarray(q1_rad, float)
    q2 = np.asarray(q2_rad, float)
    # Direction with tan(q1) = x/z and tan(q2) = y/z, scaled by cos q1 cos q2 to stay finite.
    x = np.sin(q1) * np.cos(q2)
    y = np.cos(q1) * np.sin(q2)
    z = np.cos(q1) * np.cos(q2)
    return np.arctan2(y, x), np.arctan2(np.hypot(x, y), z)
