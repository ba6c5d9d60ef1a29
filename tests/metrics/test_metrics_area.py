"""Pinhole area against analytic truth: discs and tilted planes rendered by ray casting."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kerchief.errors import DataError
from kerchief.metrics import pinhole_area, shoelace_area, unfolding_ratio

FX, FY, W, H = 610.0, 590.0, 640, 480  # deliberately fx != fy


def render_tilted_disc(radius_m: float, z0_m: float, tilt_rad: float, cx=W / 2, cy=H / 2):
    """Mask and float depth of a disc centred on the optical axis at z0, tilted about x.

    Each pixel centre casts a ray d = ((u-cx)/fx, (v-cy)/fy, 1) that meets the plane
    n.(P - P0) = 0 at P = t d; the pixel is inside when |P - P0| <= radius.
    """
    u, v = np.meshgrid(np.arange(W) + 0.0, np.arange(H) + 0.0)
    d = np.stack([(u - cx) / FX, (v - cy) / FY, np.ones_like(u)], axis=-1)
    n = np.array([0.0, -math.sin(tilt_rad), math.cos(tilt_rad)])
    p0 = np.array([0.0, 0.0, z0_m])
    t = (n @ p0) / (d @ n)
    p = d * t[..., None]
    mask = np.linalg.norm(p - p0, axis=-1) <= radius_m
    depth = np.where(mask, p[..., 2], 0.0).astype(np.float32)
    return mask, depth


@pytest.mark.parametrize("radius_m,z0_m", [(0.10, 1.0), (0.2, 0.8), (0.05, 0.45)])
def test_flat_disc_area_within_one_percent(radius_m, z0_m):
    mask, depth = render_tilted_disc(radius_m, z0_m, 0.0)
    truth = math.pi * radius_m**2
    r = pinhole_area(mask, depth, FX, FY)
    assert r.flags == ()
    assert r.valid_depth_fraction == 1.0
    assert r.median_depth_m == pytest.approx(z0_m, rel=1e-6)
    assert r.area_m2_median == pytest.approx(truth, rel=0.01)
    assert r.area_m2_per_pixel == pytest.approx(truth, rel=0.01)


def test_uint16_depth_uses_depth_scale():
    mask, depth = render_tilted_disc(0.1, 1.0, 0.0)
    depth_units = np.round(depth / 0.0001).astype(np.uint16)  # 0.1 mm units
    r = pinhole_area(mask, depth_units, FX, FY, depth_scale=0.0001)
    assert r.area_m2_median == pytest.approx(math.pi * 0.01, rel=0.01)


def test_tilted_plane_median_form_drifts_per_pixel_does_not():
    """Truth is the disc's area projected on the image-parallel plane, pi r^2 cos(tilt)
    (the unfolding ratio's rotation plane when the camera looks along the spin axis)."""
    radius_m, z0_m = 0.2, 0.6
    errors = []
    for tilt_deg in (0, 20, 40, 55, 65):
        tilt = math.radians(tilt_deg)
        mask, depth = render_tilted_disc(radius_m, z0_m, tilt)
        truth = math.pi * radius_m**2 * math.cos(tilt)
        r = pinhole_area(mask, depth, FX, FY)
        errors.append((tilt_deg, r.area_m2_median / truth - 1.0, r.area_m2_per_pixel / truth - 1.0))
    median_err = [abs(e[1]) for e in errors]
    pixel_err = [abs(e[2]) for e in errors]
    assert median_err[0] < 0.01 and pixel_err[0] < 0.01
    # the median form underestimates more and more with tilt (about 5 % at 65 degrees) ...
    assert median_err == sorted(median_err)
    assert all(e[1] < 0 for e in errors[1:])
    assert median_err[-1] > 0.04
    # ... the per-pixel form stays within 2.5 % (its residual is second order in
    # r sin(tilt) / z0) and at most half the median form's error at every tilt
    assert max(pixel_err) < 0.025
    assert all(p < 0.6 * m for p, m in zip(pixel_err[1:], median_err[1:], strict=True))


def test_projected_form_is_exact_on_a_tilted_plane_and_a_cone():
    """The per-pixel form measures the area projected square to the axis: on a plane at any
    tilt (within 0.5 %, where Z^2 alone is off by up to 2.5 %) and on a cone hanging like a
    spinning cloth (rim 4 cm below its apex), where Z^2 alone is off by about 1 %."""
    radius_m, z0_m = 0.2, 0.6
    for tilt_deg in (20, 40, 65):
        tilt = math.radians(tilt_deg)
        mask, depth = render_tilted_disc(radius_m, z0_m, tilt)
        truth = math.pi * radius_m**2 * math.cos(tilt)
        r = pinhole_area(mask, depth, FX, FY, cx=W / 2, cy=H / 2)
        assert r.area_m2_per_pixel == pytest.approx(truth, rel=0.005), tilt_deg
    u, v = np.meshgrid(np.arange(W) + 0.0, np.arange(H) + 0.0)
    a, b = (u - W / 2) / FX, (v - H / 2) / FY
    rr = np.hypot(a, b)
    for slope in (0.2, -0.2):  # Z = z0 + slope * R with R = Z * rr on the ray
        z = z0_m / (1.0 - slope * rr)
        mask = z * rr <= radius_m
        depth = np.where(mask, z, 0.0).astype(np.float32)
        truth = math.pi * radius_m**2
        r = pinhole_area(mask, depth, FX, FY, cx=W / 2, cy=H / 2)
        plain = float(np.sum(depth[mask].astype(float) ** 2)) / (FX * FY)
        assert abs(plain / truth - 1.0) > 0.01  # the uncorrected patch sum is biased
        assert r.area_m2_per_pixel == pytest.approx(truth, rel=0.004), slope


def test_invalid_depth_excluded_and_counted():
    mask, depth = render_tilted_disc(0.1, 1.0, 0.0)
    rng = np.random.default_rng(3)
    ys, xs = np.nonzero(mask)
    pick = rng.permutation(ys.size)
    n = ys.size // 10
    depth[ys[pick[:n]], xs[pick[:n]]] = np.nan
    depth[ys[pick[n : 2 * n]], xs[pick[n : 2 * n]]] = 0.0
    depth[ys[pick[2 * n : 3 * n]], xs[pick[2 * n : 3 * n]]] = -1.0
    r = pinhole_area(mask, depth, FX, FY)
    assert r.mask_px == ys.size
    assert r.valid_px == ys.size - 3 * n
    assert r.valid_depth_fraction == pytest.approx((ys.size - 3 * n) / ys.size)
    # holes neither bias the median nor shrink the compensated per-pixel area
    assert r.median_depth_m == pytest.approx(1.0, rel=1e-6)
    assert r.area_m2_per_pixel == pytest.approx(math.pi * 0.01, rel=0.01)
    assert r.flags == ()


def test_mostly_missing_depth_is_flagged_low():
    mask, depth = render_tilted_disc(0.1, 1.0, 0.0)
    depth[: H // 2 + 20] = 0
    r = pinhole_area(mask, depth, FX, FY)
    assert 0 < r.valid_depth_fraction < 0.5
    assert "low_valid_depth" in r.flags


def test_empty_mask_is_flagged_not_divided():
    mask = np.zeros((H, W), bool)
    r = pinhole_area(mask, np.ones((H, W), np.float32), FX, FY)
    assert r.flags == ("empty_mask",)
    assert r.mask_px == 0 and math.isnan(r.area_m2_median) and math.isnan(r.median_depth_m)
    assert math.isnan(unfolding_ratio(r.area_m2_per_pixel, 0.07))  # NaN, never 0


def test_mask_without_any_depth_is_flagged():
    mask, _ = render_tilted_disc(0.1, 1.0, 0.0)
    r = pinhole_area(mask, np.zeros((H, W), np.uint16), FX, FY)
    assert r.flags == ("no_valid_depth",) and r.valid_depth_fraction == 0.0
    assert math.isnan(r.area_m2_per_pixel)


def test_unfolding_of_a_disc_in_both_forms():
    mask, depth = render_tilted_disc(0.1, 1.0, 0.0)
    ref = math.pi * 0.01 * 2
    r = pinhole_area(mask, depth, FX, FY)
    assert r.area_m2_median == pytest.approx(math.pi * 0.01, rel=0.01)
    assert unfolding_ratio(r.area_m2_median, ref) == pytest.approx(0.5, rel=0.01)
    assert unfolding_ratio(r.area_m2_per_pixel, ref) == pytest.approx(0.5, rel=0.01)


@pytest.mark.parametrize(
    "call,needle",
    [
        (lambda: pinhole_area(np.ones((4, 5), bool), np.ones((4, 4)), FX, FY), "does not match"),
        (lambda: pinhole_area(np.ones((4, 4), bool), np.ones((4, 4)), 0.0, FY), "fx"),
        (lambda: pinhole_area(np.ones((4, 4), bool), np.ones((4, 4, 3)), FX, FY), "2-D"),
        (lambda: pinhole_area(np.ones(4, bool), np.ones((4, 4)), FX, FY), "2-D"),
        (lambda: unfolding_ratio(0.1, 0.0), "reference area"),
        (lambda: shoelace_area(np.zeros((2, 2))), "N>=3"),
    ],
)
def test_bad_inputs_raise_clear_errors(call, needle):
    with pytest.raises(DataError, match=needle):
        call()


def test_shoelace_area_matches_known_polygons():
    square = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float)
    assert shoelace_area(square) == pytest.approx(4.0)
    assert shoelace_area(square[::-1]) == pytest.approx(4.0)  # winding does not matter
    # the reference scene's octagon through 8 centroids: 2 sqrt(2) r_c^2
    r_c = 0.1565
    ang = np.arange(8) * math.pi / 4
    octagon = np.stack([r_c * np.cos(ang), r_c * np.sin(ang)], axis=-1)
    assert shoelace_area(octagon) == pytest.approx(2 * math.sqrt(2) * r_c**2)
    batch = np.stack([square, 2 * square])
    np.testing.assert_allclose(shoelace_area(batch), [4.0, 16.0])


def test_quadratic_fit_matches_the_svd_least_squares_of_the_design():
    """The normal-equation fit in scaled coordinates is the least-squares fit NumPy's SVD
    solver gives on the raw design (an independent solver), on a noisy curved surface."""
    from kerchief.metrics.area import _quadratic_fit

    rng = np.random.default_rng(3)
    du, dv = rng.uniform(-300, 300, 20_000), rng.uniform(-220, 220, 20_000)
    y = 0.7 + 1e-4 * du - 2e-4 * dv + 3e-7 * du * du - 1e-7 * du * dv + 2e-7 * dv * dv
    y = y + rng.normal(0, 1e-3, y.size)
    design = np.stack([np.ones_like(du), du, dv, du * du, du * dv, dv * dv], axis=1)
    want = design @ np.linalg.lstsq(design, y, rcond=None)[0]
    assert np.max(np.abs(_quadratic_fit(y, du, dv) - want)) < 1e-12
