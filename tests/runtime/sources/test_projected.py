"""ProjectedSonarImage geometry -> fan: bearings from beam vectors (z forward, x up, y starboard)."""

import math

import numpy as np
import pytest
from sonar_proposals.runtime.errors import SourceError
from sonar_proposals.runtime.sources.projected import beam_bearings_deg, projected_fan


def _dirs(bearings_deg, elevation_deg=0.0):
    b, e = np.radians(bearings_deg), math.radians(elevation_deg)
    # x up (elevation), y starboard, z forward
    return np.stack([np.full_like(b, math.sin(e)), np.sin(b) * math.cos(e), np.cos(b) * math.cos(e)], axis=1)


def test_bearings_from_vectors_hand_computed():
    dirs = np.array([[0.0, -1.0, 1.0], [0.0, 0.0, 1.0], [0.5, 1.0, math.sqrt(3.0)]])
    np.testing.assert_allclose(beam_bearings_deg(dirs), [-45.0, 0.0, 30.0], atol=1e-12)


def test_elevation_does_not_change_bearing():
    np.testing.assert_allclose(beam_bearings_deg(_dirs([-10.0, 0.0, 10.0], 20.0)), [-10, 0, 10], atol=1e-9)


@pytest.mark.parametrize(
    "dirs, match",
    [
        (np.zeros((3, 2)), "shape"),
        (np.array([[0.0, 0.0, 1.0], [0.0, 1.0, -0.1]]), "does not point forward"),
        (_dirs([0.0, 5.0, 3.0]), "monotonic"),
        (np.array([[0.0, np.nan, 1.0], [0.0, 0.0, 1.0]]), "NaN"),
    ],
)
def test_bad_vectors(dirs, match):
    with pytest.raises(SourceError, match=match):
        beam_bearings_deg(dirs)


def test_bright_cell_lands_at_its_range_and_bearing():
    bearings = np.linspace(-20.0, 20.0, 41)  # 1-degree beams
    ranges = 2.0 + 0.05 * np.arange(200)  # bin centres 2.0 .. 11.95 m
    samples = np.zeros((200, 41), np.uint8)
    samples[120, 30] = 255  # range 8.0 m, bearing +10 deg (starboard, the image's right)
    image, geom = projected_fan(samples, _dirs(bearings), ranges, metres_per_pixel=0.01)
    assert image.dtype == np.uint8
    ys, xs = np.nonzero(image == 255)
    rng, brg = geom.range_bearing(xs.mean() + 0.5, ys.mean() + 0.5)
    assert abs(rng - 8.0) < 0.03 and abs(brg - 10.0) < 0.5
    assert xs.mean() > geom.apex_x  # starboard is to the right of the apex


def test_dtypes_kept_or_refused():
    dirs, ranges = _dirs([-5.0, 0.0, 5.0]), np.array([1.0, 2.0, 3.0, 4.0])
    for dt, out in ((np.uint16, np.uint16), (np.float32, np.float32), (np.float64, np.float32)):
        image, _ = projected_fan(np.ones((4, 3), dt), dirs, ranges, height=64)
        assert image.dtype == out
    with pytest.raises(SourceError, match="int16 not supported"):
        projected_fan(np.ones((4, 3), np.int16), dirs, ranges)
    with pytest.raises(SourceError, match="3 beam directions for 2"):
        projected_fan(np.ones((4, 2), np.uint8), dirs, ranges)
    with pytest.raises(SourceError, match="5 ranges for 4"):
        projected_fan(np.ones((4, 3), np.uint8), dirs, np.arange(1.0, 6.0))
    with pytest.raises(SourceError, match="NaN"):
        projected_fan(np.full((4, 3), np.nan, np.float32), dirs, ranges)


def test_float64_beyond_float32_is_refused():
    """Finite float64 samples that float32 cannot hold would become infinite pixels: refused."""
    dirs, ranges = _dirs([-5.0, 0.0, 5.0]), np.array([1.0, 2.0, 3.0, 4.0])
    a = np.ones((4, 3), np.float64)
    a[2, 1] = 1e300
    with pytest.raises(SourceError, match=r"beyond the range of float32"):
        projected_fan(a, dirs, ranges, height=64)
    a[2, 1] = 3e38  # within it
    image, _ = projected_fan(a, dirs, ranges, height=64)
    assert np.isfinite(image).all()
