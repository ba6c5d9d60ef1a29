"""The depth band's leading edge: a cloth whose depth was exposed before its colour (it
moved in between) keeps the strip where the depth still shows the background, as the
same share of the cloth at every resolution; what lies in front, or behind and far from
the cloth, stays out."""

from __future__ import annotations

import numpy as np
import pytest

from kerchief.segmentation.classical import ClassicalConfig
from kerchief.segmentation.depth_band import depth_band, gate

CLOTH_MM, BACK_MM = 800, 2200


def _scene(scale: int, lag_px_at_1: float):
    """A disc of cloth colour (radius 40 px at scale 1) whose depth lags by ``lag`` px to
    the left; the rest of the depth is the background. Returns cloth colour mask, depth."""
    h, w = 120 * scale, 160 * scale
    yy, xx = np.mgrid[0:h, 0:w]
    cx, cy, r = 80 * scale, 60 * scale, 40 * scale
    cloth = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
    lag = lag_px_at_1 * scale
    seen = (xx - cx + lag) ** 2 + (yy - cy) ** 2 <= r * r
    depth = np.where(seen, CLOTH_MM, BACK_MM).astype(np.uint16)
    return cloth, depth, r


@pytest.mark.parametrize("scale", [1, 2, 4])
def test_the_lagging_edge_is_kept_at_every_resolution(scale):
    cloth, depth, r = _scene(scale, 1.5)  # the strip is 1.5 px at scale 1, 6 px at scale 4
    band = depth_band(depth, CLOTH_MM, 0.3, 0.001)
    lead = ClassicalConfig().depth_lead_fraction
    kept = gate(cloth, band, r, lead)
    cut = gate(cloth, band, r, 0.0)  # the band alone
    assert (kept == cloth).all()
    assert cut.sum() < cloth.sum() * (1 - 0.02)  # the band alone loses the whole strip


def test_in_front_and_far_behind_stay_out():
    cloth, depth, r = _scene(2, 1.5)
    colour = cloth.copy()
    colour[5:15, 5:15] = True  # cloth-coloured, behind, far from the cloth
    depth[60:70, 150:165] = 300  # in front of the band, on the cloth's edge
    band = depth_band(depth, CLOTH_MM, 0.3, 0.001)
    kept = gate(colour, band, r, ClassicalConfig().depth_lead_fraction)
    assert not kept[5:15, 5:15].any()
    assert not kept[60:70, 150:165].any()
    # float depth in metres reads the same
    band_m = depth_band(depth.astype(np.float32) / 1000, CLOTH_MM / 1000, 0.3, 0.001)
    assert (gate(colour, band_m, r, 0.06) == kept).all()
    # no depth, or no reference yet: the colour alone
    assert gate(colour, depth_band(None, CLOTH_MM, 0.3, 0.001), r, 0.06) is colour
    assert depth_band(depth, None, 0.3, 0.001) is None
