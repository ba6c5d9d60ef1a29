import math

import numpy as np
import pytest

from kerchief.control.design import optimise_design, rolling_profile, rolling_radius_mm
from kerchief.errors import ConfigError


def ray_ellipse_distance(psi, ho, wc, hc):
    """Independent truth: bisection for where the ray from O(0,-h_o) meets the ellipse.

    The ellipse has semi-axes l_c/2 (l_c = the crossed link's length sqrt(h_c^2 + w_c^2))
    and h_c/2 (eq. 1); the ray leaves O at angle psi from the y axis (eq. 2).
    """
    a, b = math.hypot(hc, wc) / 2, hc / 2

    def inside(r):
        x, y = r * math.sin(psi), -ho + r * math.cos(psi)
        return (x / a) ** 2 + (y / b) ** 2 < 1

    lo, hi = 0.0, 10 * (a + b)
    assert inside(lo) and not inside(hi)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if inside(mid) else (lo, mid)
    return lo


def test_paper_design_matches_its_figure():
    prof = rolling_profile(8, 35, 47)
    assert prof.r_mm[0] == pytest.approx(31.5)
    assert prof.r_mm[-1] == pytest.approx(32.2, abs=0.05)
    assert np.all(np.diff(prof.r_mm) > 0)  # the figure's curve rises monotonically
    assert prof.max_deviation_mm < 1.0


@pytest.mark.parametrize("psi_deg", [0, 10, 25, 45, 60])
def test_eq3_is_the_ray_ellipse_distance(psi_deg):
    psi = math.radians(psi_deg)
    for ho, wc, hc in [(8, 35, 47), (3, 20, 60), (12, 40, 30)]:
        expected = ray_ellipse_distance(psi, ho, wc, hc)
        assert float(rolling_radius_mm(psi, ho, wc, hc)) == pytest.approx(expected, rel=1e-9)


def test_optimiser_meets_constraints_and_beats_a_brute_force_scan():
    c = optimise_design(31.5, 1.34)
    assert c.ho_mm + c.hc_mm / 2 == pytest.approx(31.5)
    assert c.length_to_width <= 1.34 + 1e-12
    assert c.max_deviation_mm <= rolling_profile(8, 35, 47).max_deviation_mm
    scan = min(
        rolling_profile(31.5 - hc / 2, hc / ratio, hc).max_deviation_mm
        for hc in np.linspace(5, 62, 115)
        for ratio in np.linspace(0.5, 1.34, 22)
    )
    assert c.max_deviation_mm <= scan + 1e-3


@pytest.mark.parametrize(
    "kwargs,name",
    [
        ({"target_radius_mm": -1, "max_length_to_width": 1.3}, "target_radius_mm"),
        ({"target_radius_mm": 30, "max_length_to_width": 0}, "max_length_to_width"),
        ({"target_radius_mm": 30, "max_length_to_width": 1.3, "min_ho_mm": 40}, "min_ho_mm"),
    ],
)
def test_optimiser_refuses_bad_input_by_name(kwargs, name):
    with pytest.raises(ConfigError, match=name):
        optimise_design(**kwargs)


def test_bad_link_dimensions_are_refused():
    with pytest.raises(ConfigError, match="wc_mm"):
        rolling_profile(8, 0, 47)
    with pytest.raises(ConfigError, match="psi_max_deg"):
        rolling_profile(8, 35, 47, psi_max_deg=95)
