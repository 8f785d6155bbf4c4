"""runtime/perturb.py: each change of sonar and setting on a hand-made fan, its values and boxes by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sonar_proposals.runtime import perturb


def _fan(h=120, w=100, apex=(50.0, 200.0), half_deg=15.0, value=100):
    """A fan of ``2 * half_deg`` aperture, apex (x, y) below the frame, filled with ``value``."""
    ys, xs = np.mgrid[0:h, 0:w]
    bearing = np.degrees(np.arctan2(xs + 0.5 - apex[0], apex[1] - (ys + 0.5)))
    valid = (np.abs(bearing) <= half_deg) & (ys < 110)
    return np.where(valid, value, 0).astype(np.uint8), valid


BOX = np.array([[40, 50, 60, 70]], np.float32)


def test_intensity_changes_by_hand():
    image, valid = _fan()
    assert perturb.offset_db(image, BOX, valid, 10.0).image[valid][0] == 132  # 100 + 10 * 255 / 80 = 131.9
    assert perturb.offset_db(image, BOX, valid, -40.0).image[valid][0] == 0  # clipped at 0
    assert perturb.scale(image, BOX, valid, 4.0).image[valid][0] == 255  # 400 saturates
    assert perturb.scale(image, BOX, valid, 0.25).image[valid][0] == 25
    assert perturb.gamma(image, BOX, valid, 2.0).image[valid][0] == 39  # 255 * (100 / 255)^2 = 39.2
    for change in (perturb.offset_db(image, BOX, valid, 20.0), perturb.gamma(image, BOX, valid, 0.5)):
        assert (change.image[~valid] == 0).all() and change.boxes is BOX  # black stays black


def test_speckle_has_mean_one_and_the_relative_std_asked():
    image, valid = _fan()
    for s in (0.1, 0.3):
        c = perturb.speckle(image, BOX, valid, s, seed=2)
        v = c.image[valid] / 100  # 100 x at most 2.5 stays below 255: no saturation
        assert abs(v.mean() - 1) < 0.01 and abs(v.std() - s) < 0.01
        assert (c.image[~valid] == 0).all()
    assert perturb.RAYLEIGH_REL_STD == pytest.approx(0.5227, abs=1e-4)


def test_speckle_of_a_grain_is_one_factor_a_cell():
    """``grain`` g: one factor per g x g cell of the frame (cells aligned to the frame's corner, the
    last ones cut by its edge), mean 1 and the relative std asked as at a pixel's grain."""
    valid = np.ones((90, 91), bool)
    image = np.full((90, 91), 100, np.uint8)
    c = perturb.speckle(image, BOX, valid, 0.3, seed=1, grain=3)
    f = c.image.astype(np.float64) / 100
    cells = f[:, :90].reshape(30, 3, 30, 3)
    assert (cells == cells[:, :1, :, :1]).all()  # constant within each 3 x 3 cell
    last = f[:, 90].reshape(30, 3)  # column 90: cells of columns 90-92 cut by the frame's edge
    assert (last == last[:, :1]).all() and not (last[:, 0] == cells[:, 0, :, 0][:, -1]).all()
    assert abs(f.mean() - 1) < 0.03 and abs(f.std() - 0.3) < 0.03
    one = perturb.speckle(image, BOX, valid, 0.3, seed=1)  # grain 1: a factor a pixel, as before
    np.testing.assert_array_equal(one.image, perturb.speckle(image, BOX, valid, 0.3, seed=1, grain=1).image)
    assert not (one.image[:, :3] == one.image[:1, :1]).all()
    for bad in (0, 2.5):
        with pytest.raises(ValueError, match="grain"):
            perturb.speckle(image, BOX, valid, 0.3, grain=bad)


def test_geometry_changes_move_the_boxes():
    image, valid = _fan()
    down = perturb.range_down(image, BOX, valid)
    np.testing.assert_array_equal(down.boxes, [[40, 50, 60, 70]])  # 120 - 70, 120 - 50: symmetric here
    np.testing.assert_array_equal(down.image, image[::-1])
    half = perturb.resolution(image, BOX, valid, 0.5)
    assert half.image.shape == (60, 50) and np.allclose(half.boxes, BOX / 2)
    two = perturb.resolution(image, BOX, valid, 2.0)
    assert two.image.shape == (240, 200) and np.allclose(two.boxes, BOX * 2)
    assert abs(int(two.valid.sum()) - 4 * int(valid.sum())) < 0.03 * 4 * valid.sum()


def test_fan_apex_and_aperture():
    image, valid = _fan()
    ax, ay, deg = perturb.fan_apex(valid)
    assert abs(ax - 50) < 1.5 and abs(ay - 200) < 6 and abs(deg - 30) < 1.5
    narrow = perturb.aperture(image, np.array([[45, 50, 55, 60], [5, 100, 15, 110]], np.float32), valid, 14.0)
    assert narrow.boxes.tolist() == [[45, 50, 55, 60]]  # the box centred at 10 px, 17 deg off the axis: gone
    # a box wider than the 14-degree fan: cut to its pixels inside it. Row 50's centre is 149.5 px from
    # the apex (50, 200), the fan's half width there 149.5 * tan(7 deg) = 18.36 px: columns whose centre
    # x + 0.5 lies within 50 +- 18.36, 32..67; lower rows are narrower; rows 50..59 all keep pixels
    cut = perturb.aperture(
        image, np.array([[30, 50, 70, 60], [30.5, 52.25, 40, 55]], np.float32), valid, 14.0
    )
    # the second (centre 5.8 deg off the axis): rows 52..54, row 52's half width 147.5 * tan(7 deg) =
    # 18.11 px, first column 32; its fractional sides inside the fan stay as they were
    assert cut.boxes.tolist() == [[32, 50, 68, 60], [32, 52.25, 40, 55]]
    inside = perturb.aperture(image, np.array([[47.5, 50.5, 52.5, 58]], np.float32), valid, 14.0)
    assert inside.boxes.tolist() == [[47.5, 50.5, 52.5, 58]]  # wholly inside: as it was
    assert narrow.valid.sum() < 0.55 * valid.sum() and (narrow.image[~narrow.valid] == 0).all()
    wide = perturb.aperture(image, BOX, valid, 130.0)
    half_w = ay * math.sin(math.radians(65))  # 181 px either side of the apex
    assert wide.image.shape[1] >= 2 * half_w - 2 and wide.image.shape[0] == 120
    left = (wide.image.shape[1] - 100) // 2
    assert abs(float(wide.boxes[0, 0]) - (40 + left)) <= 1 and int(wide.valid.sum()) == int(valid.sum())
