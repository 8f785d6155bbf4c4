"""Copy-paste augmentation (trainer/copypaste.py): what is pasted, where, and the boxes that come with it."""

import numpy as np
import pytest
from sonar_proposals.runtime.boxes import box_iou
from sonar_proposals.trainer.copypaste import (
    SYNTH_GAIN,
    SYNTH_SHADOW,
    SYNTH_SIDE,
    Cutout,
    measured_shadow,
    object_bank,
    paste,
    synthetic_cutout,
)


def _bank():
    pix = np.full((12, 8), 200, np.uint8)
    mask = np.zeros((12, 8), bool)
    mask[2:10, 1:7] = True  # an 8 x 6 object inside its 12 x 8 box
    return [Cutout(pix, mask)]


def test_paste_puts_the_object_and_its_tight_box_inside_the_fan():
    image = np.zeros((120, 100), np.float32)
    image[20:100, 10:90] = 50.0  # the "fan": pixels > 0
    boxes = np.array([[10, 20, 30, 40]], np.float32)
    rng = np.random.default_rng(0)
    pasted = 0
    for k in range(40):
        img, out = paste(image, boxes, _bank(), 2, rng, turn=k % 2 == 1)
        assert out[:1].tolist() == boxes.tolist() and image.max() == 50.0  # inputs unchanged
        for b in out[1:]:
            pasted += 1
            x1, y1, x2, y2 = b.astype(int)
            assert 10 <= x1 < x2 <= 90 and 20 <= y1 < y2 <= 100  # inside the fan
            assert box_iou(b[None], boxes)[0, 0] <= 0.1  # off the frame's own box
            sides = sorted((x2 - x1, y2 - y1))
            assert 4 <= sides[0] <= 10 and 5 <= sides[1] <= 13  # 6 x 8, scaled by exp(+-0.4), turned
            if k % 2 == 0:  # not turned: still taller than wide
                assert y2 - y1 > x2 - x1
            assert (img[y1:y2, x1:x2] == 200).mean() > 0.7  # the object, max-blended over 50
        outside = np.ones(img.shape, bool)
        for b in out[1:]:
            x1, y1, x2, y2 = b.astype(int)
            outside[y1 - 1 : y2 + 1, x1 - 1 : x2 + 1] = False  # the dilated rim may spill one pixel
        assert np.array_equal(img[outside], image[outside])
    assert pasted > 10


def test_nothing_pasted_without_a_bank_or_count_or_room():
    image = np.ones((50, 40), np.float32)
    boxes = np.zeros((0, 4), np.float32)
    rng = np.random.default_rng(1)
    assert paste(image, boxes, [], 3, rng)[0] is image
    assert paste(image, boxes, _bank(), 0, rng)[0] is image
    dark = np.zeros((50, 40), np.float32)  # no fan pixel: no placement is ever accepted
    for _ in range(10):
        img, out = paste(dark, boxes, _bank(), 3, rng)
        assert out.shape == (0, 4) and not img.any()


@pytest.mark.data
def test_object_bank_cuts_masked_objects_and_skips_withheld_frames(data_root):
    split = data_root / "splits" / "val.txt"
    bank = object_bank(data_root, str(split))
    assert len(bank) > 300  # val: 511 boxes; tiny or mask-less ones are skipped
    assert all(c.pixels.shape == c.mask.shape and c.mask.any() for c in bank)
    assert (
        np.mean([c.pixels[c.mask].mean() > c.pixels[~c.mask].mean() for c in bank if (~c.mask).any()]) > 0.8
    )
    fewer = object_bank(data_root, str(split), exclude_classes=("Wall",))
    assert 0 < len(fewer) < len(bank)


def test_measured_shadow_is_the_band_above_over_the_strips_beside_it():
    image = np.full((60, 60), 40.0, np.float32)
    image[10:30, 20:30] = 10.0  # the band above the box (rows 10-29: as tall as the box), a quarter as bright
    box = (20, 30, 30, 50)  # xyxy: 10 wide, 20 tall
    assert measured_shadow(image, box) == pytest.approx(0.25)
    image[10:30, 20:30] = 80.0  # brighter above: no shadow, clipped to 1
    assert measured_shadow(image, box) == 1.0
    image[:30] = 0.0  # the band is outside the fan
    assert measured_shadow(image, box) == 1.0


def test_synthetic_cutouts_are_generic_shapes_with_a_shadow():
    rng = np.random.default_rng(2)
    cuts = [synthetic_cutout(rng) for _ in range(200)]
    sides = np.array([max(c.mask.shape) for c in cuts])  # turned: 1/sqrt(2) to sqrt(2) of the longer side
    assert sides.min() >= SYNTH_SIDE[0] / np.sqrt(2) - 1 and sides.max() <= SYNTH_SIDE[1] * np.sqrt(2) + 3
    assert np.median(sides) > 2 * SYNTH_SIDE[0]  # log-uniform: not all small
    assert all(c.relative and c.pixels.shape == c.mask.shape and c.mask.any() for c in cuts)
    assert all(SYNTH_SHADOW[0] <= c.shadow <= SYNTH_SHADOW[1] and 0.5 <= c.shadow_len <= 2.0 for c in cuts)
    assert all(
        c.mask[0].any() and c.mask[-1].any() and c.mask[:, 0].any() and c.mask[:, -1].any() for c in cuts
    )
    gains = np.array([c.pixels[c.mask].mean() for c in cuts if c.mask.sum() > 200])
    assert SYNTH_GAIN[0] * 0.6 < gains.min() and gains.max() < SYNTH_GAIN[1] * 1.1  # ramp 0.6-1.0


def test_pasted_shadow_darkens_the_band_above_and_relative_pixels_follow_the_background():
    image = np.zeros((100, 60), np.float32)
    image[5:95, 5:55] = 50.0
    mask = np.zeros((10, 6), bool)
    mask[:, 2:4] = True  # a 2-pixel-wide rod
    cut = Cutout(np.full((10, 6), 2.0, np.float32), mask, shadow=0.5, shadow_len=1.5, relative=True)
    rng = np.random.default_rng(0)
    for _ in range(20):
        img, out = paste(image, np.zeros((0, 4), np.float32), [cut], 1, rng)
        if len(out) == 0:
            continue
        x1, y1, x2, y2 = out[0].astype(int)
        assert x2 - x1 >= 1 and (img[y1:y2, x1:x2] == 100.0).all()  # 2 x the background's median 50
        above = img[max(y1 - 15, 0) : y1, x1:x2]  # 1.5 x the pasted height above: 25 in the fan
        assert np.isin(above, (0.0, 25.0)).all() and (above == 25.0).any()
        assert (img == 50.0).sum() + (img == 0.0).sum() + (img == 100.0).sum() + (
            img == 25.0
        ).sum() == img.size


def test_paste_makes_objects_without_a_bank():
    image = np.full((200, 200), 30.0, np.float32)
    rng = np.random.default_rng(4)
    boxes = np.zeros((0, 4), np.float32)
    got = [paste(image, boxes, [], 3, rng, synthetic=1.0)[1] for _ in range(20)]
    assert sum(len(b) for b in got) > 15
    assert paste(image, boxes, [], 3, rng, synthetic=0.0)[0] is image


def test_each_made_shape_has_its_look():
    from sonar_proposals.trainer.copypaste import SHAPES

    rng = np.random.default_rng(5)
    for kind in SHAPES:
        cuts = [synthetic_cutout(rng, (kind,)) for _ in range(60)]
        assert all(c.relative and c.pixels.shape == c.mask.shape and c.mask.any() for c in cuts), kind
        assert all(c.boxed_shadow == (kind == "upright") for c in cuts), kind
    rings = [synthetic_cutout(rng, ("ring",)) for _ in range(60)]
    # a ring with half axes >= 3 px has a hole: its centre pixel is not part of it
    holed = [c for c in rings if min(c.mask.shape) >= 12]
    assert holed and all(not c.mask[c.mask.shape[0] // 2, c.mask.shape[1] // 2] for c in holed)
    beads = [synthetic_cutout(rng, ("beads",)) for _ in range(60)]
    assert np.median([c.mask.mean() for c in beads]) < 0.5  # discs along a line: mostly empty box
    ups = [synthetic_cutout(rng, ("upright",)) for _ in range(200)]
    assert all(c.mask.shape[0] > c.mask.shape[1] for c in ups)  # long along the range axis
    assert all(0.15 <= c.shadow <= 0.5 and 1.0 <= c.shadow_len <= 4.0 for c in ups)
    assert all(8 - 1 <= c.mask.shape[0] <= 40 + 1 for c in ups)


def _rows_in_pieces(mask: np.ndarray) -> int:
    """How many rows of ``mask`` hold more than one run of pixels (a convex shape has none)."""
    starts = np.diff(np.pad(mask.astype(np.int8), ((0, 0), (1, 0))), axis=1) == 1
    return int((starts.sum(axis=1) > 1).sum())


def test_a_blob_is_irregular_and_uneven_where_an_ellipse_is_not():
    rng = np.random.default_rng(6)
    ellipses = [synthetic_cutout(rng, ("ellipse",)) for _ in range(60)]
    blobs = [synthetic_cutout(rng, ("blob",)) for _ in range(60)]
    assert all(_rows_in_pieces(c.mask) == 0 for c in ellipses)
    assert sum(_rows_in_pieces(c.mask) > 0 for c in blobs) > 30  # gaps, holes or parts
    # the outline's bumps stay within 1.64 of the ellipse's (longer side <= 120 px): a 1.7 x grid holds them
    assert all(max(c.mask.shape) <= 1.7 * 120 + 2 for c in blobs)


def test_the_smooth_field_varies_over_cells_not_pixels():
    from sonar_proposals.trainer.copypaste import _smooth_field

    f = _smooth_field(np.random.default_rng(7), (50, 81), 3)  # 3 x 3 cells: corners at (0|49, 0|40|80)
    assert f.shape == (50, 81) and f.min() >= 0 and f.max() <= 1
    # bilinear between grid values: a step of one pixel moves it at most 1 / (pixels per cell)
    assert np.abs(np.diff(f, axis=0)).max() <= 1 / 24.5 + 1e-6
    assert np.abs(np.diff(f, axis=1)).max() <= 1 / 40 + 1e-6
    assert f.max() - f.min() > 0.2  # ... yet it does vary across the shape


def test_an_upright_objects_box_takes_in_its_shadow():
    image = np.zeros((200, 120), np.float32)
    image[5:195, 5:115] = 50.0
    mask = np.ones((12, 8), bool)
    cut = Cutout(np.full((12, 8), 2.0, np.float32), mask, 0.2, 2.0, relative=True, boxed_shadow=True)
    rng = np.random.default_rng(1)
    seen = 0
    for _ in range(30):
        img, out = paste(image, np.zeros((0, 4), np.float32), [cut], 1, rng)
        if len(out) == 0:
            continue
        seen += 1
        x1, y1, x2, y2 = out[0].astype(int)
        h = y2 - y1
        base = img[y2 - h // 3 : y2, x1:x2]  # the object: 2 x the background's median
        band = img[y1 : y2 - h // 3 - 1, x1:x2]  # above it, inside the box: its shadow, 0.2 x 50
        assert h == 3 * (h // 3) and (base == 100.0).all() and (band == 10.0).all()
        assert y1 >= 5 and (img[:y1, x1:x2] != 10.0).all()  # the shadow ends where the box does
    assert seen > 8


def test_shapes_are_checked():
    from sonar_proposals.runtime.errors import ConfigError
    from sonar_proposals.trainer.copypaste import check_paste, shapes_arg

    assert shapes_arg("ring, beads,ring") == ("ring", "beads")
    with pytest.raises(Exception, match="unknown shape 'cube'"):
        shapes_arg("ring,cube")
    with pytest.raises(ConfigError, match="name at least one"):
        check_paste(1, 1.0, ())
