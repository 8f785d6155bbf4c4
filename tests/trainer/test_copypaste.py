"""Copy-paste augmentation (trainer/copypaste.py): what is pasted, where, and the boxes that come with it."""

import numpy as np
import pytest
from sonar_proposals.runtime.boxes import box_iou
from sonar_proposals.runtime.errors import ConfigError
from sonar_proposals.runtime.synth import synth_frame
from sonar_proposals.trainer.copypaste import _cast_shadow, check_paste, current_settings, paste


def _fan():
    image = np.zeros((200, 160), np.float32)
    image[20:190, 10:150] = 50.0  # the "fan": pixels > 0
    return image


def test_paste_puts_made_objects_inside_the_fan_and_off_the_frames_boxes():
    image = _fan()
    boxes = np.array([[10, 20, 60, 70]], np.float32)
    rng = np.random.default_rng(0)
    pasted = 0
    for _ in range(40):
        img, out = paste(image, boxes, 2, rng)
        assert out[:1].tolist() == boxes.tolist() and image.max() == 50.0  # inputs unchanged
        assert out.dtype == np.float32 and len(out) <= 3
        for b in out[1:]:
            pasted += 1
            x1, y1, x2, y2 = b.astype(int)
            assert 10 <= x1 < x2 <= 150 and 20 <= y1 < y2 <= 190  # inside the fan
            assert box_iou(b[None], boxes)[0, 0] <= 0.1  # off the frame's own box
            assert min(x2 - x1, y2 - y1) >= 1 and (img[y1:y2, x1:x2] > 50).any()  # a return, brighter
        assert (img[image == 0] == 0).all()  # nothing outside the fan, shadows included
        below = np.ones(img.shape, bool)  # what no pasted object or its shadow (above it) can reach
        for x1, _, x2, y2 in out[1:].astype(int):
            below[:y2, x1:x2] = False
        assert np.array_equal(img[below], image[below])
    assert pasted > 20


def test_nothing_pasted_without_a_count_or_room():
    image = np.ones((50, 40), np.float32)
    boxes = np.zeros((0, 4), np.float32)
    rng = np.random.default_rng(1)
    assert paste(image, boxes, 0, rng)[0] is image
    dark = np.zeros((50, 40), np.float32)  # no fan pixel: no placement is ever accepted
    for _ in range(10):
        img, out = paste(dark, boxes, 3, rng)
        assert out.shape == (0, 4) and not img.any()


def test_the_shadow_is_the_band_above_each_column():
    img = np.full((20, 6), 40.0, np.float32)
    m = np.zeros((4, 3), bool)
    m[1:, 0] = True  # column 0 starts one row down
    m[:, 2] = True
    _cast_shadow(img, m, 10, 1, 0.5, 1.5)  # 1.5 x 4 rows = 6 rows above each column's top
    want = np.full((20, 6), 40.0, np.float32)
    want[5:11, 1] = 20.0  # column 0 of the mask: its top is row 11
    want[4:10, 3] = 20.0
    assert np.array_equal(img, want)
    _cast_shadow(img, m, 10, 1, 1.0, 1.5)  # no darkening: nothing changes
    assert np.array_equal(img, want)


# Computed at 648cba9 (the last commit with the cut-out bank, the turns, edges and other shapes) with
# paste(image, boxes, [], 2, rng, False, 1.0, ("ellipse", "bar"), 0.0): the pasted boxes, the frame's
# sum and the generator's next draw, per seed. The bundled fast and the published folds were trained on
# these objects: the same draws, the same pixels.
AT_648CBA9 = [
    ([[112, 39, 139, 53], [112, 59, 262, 176]], 3942693.0, 889125),
    ([], 4302750.0, 379924),
    ([[112, 289, 123, 301], [132, 224, 145, 232]], 2273272.9, 219066),
    ([[186, 196, 201, 213]], 2716624.4, 561030),
    ([[188, 155, 222, 205], [172, 126, 192, 134]], 3167811.8, 321418),
    ([[80, 88, 157, 153]], 4889136.1, 700271),
]


@pytest.mark.parametrize("seed", range(len(AT_648CBA9)))
def test_made_objects_are_pasted_draw_for_draw_as_at_648cba9(seed):
    f = synth_frame(seed)
    rng = np.random.default_rng(seed)
    img, out = paste(f.image.astype(np.float32), f.boxes, 2, rng)
    boxes, total, following = AT_648CBA9[seed]
    assert out[len(f.boxes) :].astype(int).tolist() == boxes
    assert float(img.sum(dtype=np.float64)) == pytest.approx(total, abs=0.2)
    assert int(rng.integers(1000000)) == following


def test_paste_count_is_checked():
    check_paste(0)
    check_paste(2)
    with pytest.raises(ConfigError, match="--paste -1: a count >= 0"):
        check_paste(-1)


def test_an_old_checkpoints_made_share_is_dropped():
    """The bundled checkpoints (trained as --paste-synthetic 1) record paste_synthetic; current_settings
    drops it (and paste_made, the name after it) where it is 1 or nothing is pasted, and keeps every
    other key."""
    pytest.importorskip("torch")
    from pathlib import Path

    import sonar_proposals.trainer as trainer_pkg
    from sonar_proposals.export.checkpoint import read_checkpoint

    path = Path(trainer_pkg.__file__).parent / "models" / "fast.pt"
    config = read_checkpoint(path)["training"]["config"]
    assert config["paste_synthetic"] == 1.0 and config["paste"] == 2 and "paste_made" not in config
    now = current_settings(config, path)
    assert now == {k: v for k, v in config.items() if k != "paste_synthetic"}
    assert current_settings({"paste": 2, "paste_made": 1.0}, "x") == {"paste": 2}
    assert current_settings({"paste": 0, "paste_made": 0.0, "hold": 5}, "x") == {"paste": 0, "hold": 5}
    assert current_settings({"paste_synthetic": 0.0}, "x") == {}  # nothing pasted: no cut-outs


@pytest.mark.parametrize("key", ["paste_synthetic", "paste_made"])
def test_a_recorded_share_of_cut_outs_is_one_line_naming_the_file(key):
    with pytest.raises(ConfigError) as err:
        current_settings({"paste": 2, key: 0.5}, "runs/x/run.json")
    msg = str(err.value)
    assert msg.startswith(f"runs/x/run.json: {key} 0.5 with paste 2: made by cut-out objects")
    assert "648cba9" in msg and "\n" not in msg
