"""Copy-paste augmentation (trainer/copypaste.py): what is pasted, where, and the boxes that come with it."""

import numpy as np
import pytest
from sonar_proposals.runtime.boxes import box_iou
from sonar_proposals.trainer.copypaste import measured_shadow, object_bank, paste
from sonar_proposals.trainer.made import Cutout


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


def test_paste_marks_where_each_pasted_object_is_seen():
    image = np.zeros((120, 100), np.float32)
    image[20:100, 10:90] = 50.0
    boxes = np.array([[10, 20, 30, 40]], np.float32)
    for seed in range(10):
        rng, again = np.random.default_rng(seed), np.random.default_rng(seed)
        fg = np.zeros(image.shape, bool)
        img, out = paste(image, boxes, _bank(), 2, rng, fg=fg)
        same_img, same_out = paste(image, boxes, _bank(), 2, again)  # fg draws nothing
        assert np.array_equal(img, same_img) and np.array_equal(out, same_out)
        inside = np.zeros(image.shape, bool)
        for b in out[1:]:
            x1, y1, x2, y2 = b.astype(int)
            inside[y1:y2, x1:x2] = True
            assert fg[y1:y2, x1:x2].any()
        assert not fg[~inside].any()  # the frame's own box is not marked: its mask is the caller's
        assert (img[fg] == 200).all()  # where marked, the object's pixels were blended in


def test_across_the_edge_an_object_is_seen_inside_the_fan_only_and_boxed_whole():
    image = np.zeros((120, 100), np.float32)
    image[20:100, 10:90] = 50.0  # the "fan"
    boxes = np.zeros((0, 4), np.float32)
    rng = np.random.default_rng(1)
    pasted = 0
    for _ in range(40):
        img, out = paste(image, boxes, _bank(), 2, rng, edge=1.0)
        assert (img[image == 0] == 0).all()  # nothing is seen outside the fan
        for b in out:
            pasted += 1
            x1, y1, x2, y2 = b.astype(int)
            inside = (max(x1, 10), max(y1, 20), min(x2, 90), min(y2, 100))
            assert (x1, y1, x2, y2) != inside  # the box crosses the fan's edge
            seen = (img[y1:y2, x1:x2] == 200).sum()  # the object's pixels that show (background 50)
            assert 0.3 <= seen / ((x2 - x1) * (y2 - y1)) <= 0.9  # a rectangle fills its box: 30-90 % shows
    assert pasted > 10


def test_across_the_edge_takes_30_to_90_percent_inside():
    from sonar_proposals.trainer.copypaste import _across

    fan = np.zeros((4, 10), bool)
    fan[:, :5] = True
    whole = np.ones((4, 10), bool)
    assert _across(fan, whole).tolist() == fan.tolist()  # half inside: its left half is seen
    assert _across(np.ones((4, 10), bool), whole) is None  # wholly inside: not across
    fan[:, 2:] = False
    assert _across(fan, whole) is None  # 20 % inside: too little to see
    fan[:, :9] = True
    assert _across(fan, whole) is not None  # 90 %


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
    from sonar_proposals.trainer.copypaste import check_paste
    from sonar_proposals.trainer.made import shapes_arg

    assert shapes_arg("ring, beads,ring") == ("ring", "beads")
    with pytest.raises(Exception, match="unknown shape 'cube'"):
        shapes_arg("ring,cube")
    with pytest.raises(ConfigError, match="name at least one"):
        check_paste(1, 1.0, ())
