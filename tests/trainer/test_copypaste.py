"""Copy-paste augmentation (trainer/copypaste.py): what is pasted, where, and the boxes that come with it."""

import numpy as np
import pytest
from sonar_proposals.runtime.boxes import box_iou
from sonar_proposals.trainer.copypaste import Cutout, object_bank, paste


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
