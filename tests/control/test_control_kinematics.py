import math

import numpy as np
import pytest

from kerchief.control.kinematics import (
    beta_for_fingertip_radius,
    encoder_angles_rad,
    fingertip_position_m,
    fingertip_radius_m,
    forward_kinematics,
    forward_kinematics_product,
    joint_angles_from_tendons,
    joints_from_encoder_angles,
    joints_from_motor_revolutions,
    motor_revolutions,
    motor_revolutions_from_joints,
    tendon_displacements_m,
)
from kerchief.errors import ConfigError
from kerchief.types import WristGeometry

RNG = np.random.default_rng(7)
ANGLES = list(
    zip(RNG.uniform(-math.pi, math.pi, 40), RNG.uniform(-math.pi / 2, math.pi / 2, 40), strict=True)
)


def paper_printed_matrix(a, b, d):
    """The closed form exactly as printed in the paper (with its typos)."""
    C, S = math.cos, math.sin
    return np.array(
        [
            [
                1 - 2 * C(a) ** 2 * S(b / 2) ** 2,
                -2 * S(2 * a) * S(b / 2) ** 2,
                C(a) * S(b),
                d * C(a) * S(b / 2),
            ],
            [
                -2 * S(2 * a) * S(b / 2) ** 2,
                1 - 2 * S(a) ** 2 * S(b / 2) ** 2,
                S(a) * S(b),
                d * S(a) * S(b / 2),
            ],
            [-C(a) * S(b), -S(a) * S(b), C(b), d * C(b)],
            [0, 0, 0, 1],
        ]
    )


@pytest.mark.parametrize("alpha,beta", ANGLES)
def test_fk_equals_product_and_is_a_proper_rotation(alpha, beta):
    h = forward_kinematics(alpha, beta, 0.063)
    np.testing.assert_allclose(h, forward_kinematics_product(alpha, beta, 0.063), atol=1e-12)
    r = h[:3, :3]
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)


def test_fk_is_vectorised():
    a = np.array([0.1, 0.2, -1.0])
    b = np.array([0.3, 0.0, 1.2])
    h = forward_kinematics(a, b, 0.05)
    assert h.shape == (3, 4, 4)
    for i in range(3):
        np.testing.assert_allclose(h[i], forward_kinematics_product(a[i], b[i], 0.05), atol=1e-12)


def test_paper_printed_matrix_differs_from_the_product():
    a, b, d = 0.7, 0.9, 0.063
    printed = paper_printed_matrix(a, b, d)
    true = forward_kinematics_product(a, b, d)
    diff = np.abs(printed - true) > 1e-6
    # the spurious factor 2 on (0,1)/(1,0) and D cos(b) instead of D cos(b/2) at (2,3)
    assert diff[0, 1] and diff[1, 0] and diff[2, 3]
    assert diff.sum() == 3
    r = printed[:3, :3]
    assert not np.allclose(r.T @ r, np.eye(3), atol=1e-3)  # the printed one is not a rotation
    fixed = printed.copy()
    fixed[0, 1] = fixed[1, 0] = printed[0, 1] / 2
    fixed[2, 3] = d * math.cos(b / 2)
    np.testing.assert_allclose(fixed, true, atol=1e-12)


def test_fingertip_is_offset_along_end_z():
    g = WristGeometry()
    for a, b in ANGLES[:10]:
        h = forward_kinematics_product(a, b, g.d_m)
        expected = (h @ np.array([0, 0, g.fingertip_offset_m, 1.0]))[:3]
        np.testing.assert_allclose(fingertip_position_m(a, b, g), expected, atol=1e-12)


def test_beta_inverse_of_fingertip_radius():
    g = WristGeometry()
    beta = np.linspace(0.0, math.pi / 2, 50)
    np.testing.assert_allclose(
        beta_for_fingertip_radius(fingertip_radius_m(beta, g), g), beta, atol=1e-10
    )
    # DESIGN.md: beta = 12 deg puts the fingertip on a circle of about 3.8 cm
    assert fingertip_radius_m(math.radians(12), g) == pytest.approx(0.038, abs=0.0005)
    with pytest.raises(ConfigError, match="outside the reachable"):
        beta_for_fingertip_radius(0.5, g)
    with pytest.raises(ConfigError, match="outside the reachable"):
        beta_for_fingertip_radius(-0.01, g)


def test_tendon_inverse_round_trips_over_beta_0_to_90():
    g = WristGeometry()
    alpha = RNG.uniform(-math.pi, math.pi, 500)
    beta = RNG.uniform(1e-6, math.pi / 2 - 1e-6, 500)
    a2, b2 = joint_angles_from_tendons(*tendon_displacements_m(alpha, beta, g), g)
    np.testing.assert_allclose(b2, beta, atol=1e-7)
    np.testing.assert_allclose(np.angle(np.exp(1j * (a2 - alpha))), 0, atol=1e-7)


def test_tendon_formula_and_bad_displacements():
    g = WristGeometry()
    l_r, l_p = tendon_displacements_m(0.0, math.radians(30), g)
    assert l_r == pytest.approx(g.w_m * math.sin(math.pi / 4) * 0.5)
    assert l_p == pytest.approx(g.w_m * math.cos(math.pi / 4) * 0.5)
    with pytest.raises(ConfigError, match="exceed the tunnel width"):
        joint_angles_from_tendons(0.03, 0.03, g)
    a, b = joint_angles_from_tendons(0.03, 0.03, g, strict=False)
    assert math.isnan(a) and math.isnan(b)


def test_motor_revolutions_through_spool():
    g = WristGeometry()
    assert motor_revolutions(2 * math.pi * g.spool_radius_m, g) == pytest.approx(1.0)
    m1, m2 = motor_revolutions_from_joints(0.4, 0.5, g)
    a, b = joints_from_motor_revolutions(m1, m2, g)
    assert (float(a), float(b)) == pytest.approx((0.4, 0.5))


def test_encoder_model_is_decoupled_and_invertible():
    beta = math.radians(20)
    q1, q2 = encoder_angles_rad(0.0, beta)  # bending in the xz plane: only encoder 1 moves
    assert (float(q1), float(q2)) == pytest.approx((beta, 0.0))
    q1, q2 = encoder_angles_rad(math.pi / 2, beta)
    assert (float(q1), float(q2)) == pytest.approx((0.0, beta), abs=1e-12)
    alpha = RNG.uniform(-math.pi, math.pi, 300)
    b = RNG.uniform(1e-4, math.radians(89), 300)
    a2, b2 = joints_from_encoder_angles(*encoder_angles_rad(alpha, b))
    np.testing.assert_allclose(b2, b, atol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (a2 - alpha))), 0, atol=1e-9)
