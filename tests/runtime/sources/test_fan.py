"""Polar-to-fan conversion: geometry, cell mapping, dtypes, caching and errors (hand-computed values)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sonar_proposals.runtime.errors import ConfigError, ImageError
from sonar_proposals.runtime.sources.fan import DEFAULT_HEIGHT, cell_edges, fan_map, polar_to_fan

# 10 beams, 5 deg apart, centres -22.5..22.5 deg (cells -25..25); 100 range cells over 2..12 m.
BEARINGS = -22.5 + 5.0 * np.arange(10)
WINDOW = {"range_start": 2.0, "range_stop": 12.0}


def _pixel_centres(shape):
    h, w = shape
    return np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)


def test_cell_edges_are_midpoints_with_half_spacing_outside():
    np.testing.assert_allclose(cell_edges([1.0, 2.0, 4.0], "x"), [0.5, 1.5, 3.0, 5.0])


def test_geometry_of_a_known_sector():
    fmap = fan_map(BEARINGS, unit="deg", n_ranges=100, metres_per_pixel=0.01, **WINDOW)
    # half width 12 sin 25 = 5.0714 m -> 1015 px; depth 12 - 2 cos 25 = 10.1874 m -> 1019 px.
    assert fmap.shape == (1019, 1015)
    g = fmap.geometry
    assert (g.apex_x, g.metres_per_pixel, g.orientation_deg) == (507.5, 0.01, 0.0)
    assert g.apex_y == pytest.approx(1200.0)
    # The apex is below the image, centred; the far arc touches row 0 on the boresight.
    assert g.range_bearing(507.5, 0.0) == pytest.approx((12.0, 0.0))


def test_one_bright_cell_lands_at_its_range_and_bearing():
    samples = np.zeros((100, 10), np.uint8)
    samples[70, 3] = 200  # range cell [9.0, 9.1) m, beam 3: centre -7.5 deg, cell [-10, -5) deg
    image, g = polar_to_fan(samples, BEARINGS, unit="deg", metres_per_pixel=0.01, **WINDOW)
    ys, xs = np.nonzero(image)
    assert set(image[ys, xs].tolist()) == {200}
    rng, brg = g.range_bearing(xs + 0.5, ys + 0.5)
    assert rng.min() >= 9.0 and rng.max() < 9.1
    assert brg.min() >= -10.0 and brg.max() < -5.0
    assert rng.mean() == pytest.approx(9.05, abs=0.005)
    assert brg.mean() == pytest.approx(-7.5, abs=0.05)
    # Area of the cell: (5 deg in rad) * (9.1^2 - 9.0^2) / 2 = 0.07898 m^2 = 789.8 pixels of 1 cm^2.
    assert len(xs) == pytest.approx(789.8, rel=0.02)


def test_far_arc_and_side_edges_within_one_pixel():
    fmap = fan_map(BEARINGS, unit="deg", n_ranges=100, height=300, **WINDOW)
    rng, brg = fmap.geometry.range_bearing(*_pixel_centres(fmap.shape))
    inside = fmap.mask
    m = fmap.geometry.metres_per_pixel
    assert m == pytest.approx((12.0 - 2.0 * math.cos(math.radians(25.0))) / 300)
    assert 12.0 - m <= rng[inside].max() < 12.0
    assert 2.0 <= rng[inside].min() <= 2.0 + m
    expected = (rng >= 2.0) & (rng < 12.0) & (brg >= -25.0) & (brg < 25.0)
    np.testing.assert_array_equal(inside, expected)
    one_pixel_deg = math.degrees(m / 12.0)
    assert brg[inside].min() == pytest.approx(-25.0, abs=one_pixel_deg)
    assert brg[inside].max() == pytest.approx(25.0, abs=one_pixel_deg)


def test_every_pixel_maps_to_the_beam_cell_containing_it():
    fmap = fan_map(BEARINGS, unit="deg", n_ranges=100, height=200, **WINDOW)
    rng, brg = fmap.geometry.range_bearing(*_pixel_centres(fmap.shape))
    inside = fmap.mask
    beam = fmap.lut[inside] % 10
    ring = fmap.lut[inside] // 10
    np.testing.assert_array_equal(beam, np.floor((brg[inside] + 25.0) / 5.0).astype(int))
    np.testing.assert_array_equal(ring, np.floor((rng[inside] - 2.0) / 0.1).astype(int))


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
def test_dtype_is_kept_and_values_copied(dtype):
    samples = (np.arange(1000).reshape(100, 10) % 250 + 1).astype(dtype)
    image, _ = polar_to_fan(samples, BEARINGS, unit="deg", height=150, **WINDOW)
    assert image.dtype == dtype
    fmap = fan_map(BEARINGS, unit="deg", n_ranges=100, height=150, **WINDOW)
    inside = fmap.mask
    np.testing.assert_array_equal(image[inside], samples.reshape(-1)[fmap.lut[inside]])
    assert (image[~inside] == 0).all() and (image[inside] > 0).all()


def test_descending_bearings_and_radians_give_the_same_fan():
    rs = np.random.default_rng(0)
    samples = rs.integers(1, 255, (100, 10), dtype=np.uint8)
    ref, g = polar_to_fan(samples, BEARINGS, unit="deg", height=160, **WINDOW)
    flipped, g2 = polar_to_fan(samples[:, ::-1], BEARINGS[::-1], unit="deg", height=160, **WINDOW)
    rad, g3 = polar_to_fan(samples, np.radians(BEARINGS), unit="rad", height=160, **WINDOW)
    np.testing.assert_array_equal(flipped, ref)
    np.testing.assert_array_equal(rad, ref)
    assert g == g2 == g3


def test_range_centres_equal_the_window():
    rs = np.random.default_rng(1)
    samples = rs.integers(1, 255, (100, 10), dtype=np.uint8)
    ref, g = polar_to_fan(samples, BEARINGS, unit="deg", height=160, **WINDOW)
    centres = 2.05 + 0.1 * np.arange(100)
    image, g2 = polar_to_fan(samples, BEARINGS, unit="deg", ranges=centres, height=160)
    assert g2.metres_per_pixel == pytest.approx(g.metres_per_pixel)
    assert (image != ref).mean() < 1e-3  # only pixels exactly on a cell edge may differ by rounding
    down, _ = polar_to_fan(samples[::-1], BEARINGS, unit="deg", ranges=centres[::-1], height=160)
    np.testing.assert_array_equal(down, image)


def test_width_target_and_default_height():
    assert fan_map(BEARINGS, unit="deg", n_ranges=100, width=200, **WINDOW).shape[1] == 200
    assert fan_map(BEARINGS, unit="deg", n_ranges=100, **WINDOW).shape[0] == DEFAULT_HEIGHT == 480


def test_lookup_is_cached_per_geometry():
    a = fan_map(BEARINGS, unit="deg", n_ranges=100, height=123, **WINDOW)
    assert fan_map(BEARINGS.copy(), unit="deg", n_ranges=100, height=123, **WINDOW) is a
    assert fan_map(BEARINGS, unit="deg", n_ranges=100, height=124, **WINDOW) is not a
    assert not a.lut.flags.writeable


def test_wide_fan_beyond_90_degrees():
    bearings = np.linspace(-120.0, 120.0, 25)  # 10 deg apart, cells -125..125
    fmap = fan_map(bearings, unit="deg", range_start=0.0, range_stop=10.0, n_ranges=50, metres_per_pixel=0.1)
    # x: +-10 m (the 90 deg points) -> 200 px; y: 10 m up to 10 cos 125 = -5.736 m down -> 158 px.
    assert fmap.shape == (158, 200)
    rng, brg = fmap.geometry.range_bearing(*_pixel_centres(fmap.shape))
    assert brg[fmap.mask].max() == pytest.approx(125.0, abs=1.0)


@pytest.mark.parametrize(
    ("kwargs", "text"),
    [
        ({"unit": "grad"}, "unit"),
        ({"unit": "deg", "metres_per_pixel": 0.1, "height": 100}, "at most one"),
        ({"unit": "deg", "metres_per_pixel": -1.0}, "metres_per_pixel"),
        ({"unit": "deg", "height": 0}, "height"),
        ({"unit": "deg", "metres_per_pixel": 1e-5}, "coarser"),
    ],
)
def test_bad_settings_raise_config_error(kwargs, text):
    with pytest.raises(ConfigError, match=text):
        fan_map(BEARINGS, n_ranges=100, **WINDOW, **kwargs)


def test_bad_geometry_raises_config_error():
    with pytest.raises(ConfigError, match="monotonic"):
        fan_map([0.0, 1.0, 0.5], unit="deg", n_ranges=10, **WINDOW)
    with pytest.raises(ConfigError, match="at least 2"):
        fan_map([0.0], unit="deg", n_ranges=10, **WINDOW)
    with pytest.raises(ConfigError, match="range_start < range_stop"):
        fan_map(BEARINGS, unit="deg", range_start=5.0, range_stop=5.0, n_ranges=10)
    with pytest.raises(ConfigError, match="not both"):
        fan_map(BEARINGS, unit="deg", ranges=[1.0, 2.0], range_start=1.0, range_stop=2.0)
    with pytest.raises(ConfigError, match="-180..180"):
        fan_map([-170.0, 0.0, 170.0], unit="deg", n_ranges=10, **WINDOW)
    with pytest.raises(ConfigError, match="9 bearings for 10"):
        polar_to_fan(np.zeros((100, 10), np.uint8), BEARINGS[:9], unit="deg", **WINDOW)


def test_bad_samples_raise_image_error():
    fmap = fan_map(BEARINGS, unit="deg", n_ranges=100, height=100, **WINDOW)
    with pytest.raises(ImageError, match="shape"):
        fmap.convert(np.zeros((99, 10), np.uint8))
    with pytest.raises(ImageError, match="uint8, uint16 or float32"):
        fmap.convert(np.zeros((100, 10), np.int64))
