"""The rescorer's training examples (trainer/rescore_crops.py)."""

import numpy as np
import pytest
from sonar_proposals.runtime.boxes import box_iou
from sonar_proposals.runtime.engine import Engine
from sonar_proposals.runtime.synth import synth_frame
from sonar_proposals.trainer.rescore_config import RescoreTrainConfig
from sonar_proposals.trainer.rescore_crops import (
    _object_crops,
    _weights,
    jittered,
    proposal_crops,
)


def test_jittered_boxes_stay_near_their_box_and_inside_the_frame():
    gt = np.array([[10, 20, 50, 100], [0, 0, 30, 30]], np.float32)
    rng = np.random.default_rng(0)
    j = jittered(gt, 200, (120, 60), rng)
    assert j.dtype == np.float32 and 380 <= len(j) <= 400  # 2 x 200, a few too thin dropped
    assert j[:, 0].min() >= 0 and j[:, 1].min() >= 0 and j[:, 2].max() <= 60 and j[:, 3].max() <= 120
    best = box_iou(j, gt).max(1)
    assert np.median(best) > 0.6 and (best > 0.3).mean() > 0.95  # sd 0.1 of the side, 0.2 in log size
    assert jittered(gt, 0, (120, 60), rng).shape == (0, 4)
    assert jittered(np.zeros((0, 4), np.float32), 3, (120, 60), rng).shape == (0, 4)


def test_paste_adds_objects_to_the_training_frames_only():
    frames = [(f.image, f.boxes) for f in (synth_frame(s) for s in range(4))]
    own = sum(len(b) for _, b in frames)
    engine = Engine("fast")
    cfg = RescoreTrainConfig(per_frame=20, paste=3, paste_synthetic=1.0)
    gts = proposal_crops(engine, frames, cfg, False, rng=np.random.default_rng(0)).boxes
    assert sum(len(g) for g in gts) > own  # 0-3 made objects per frame
    assert all(len(g) >= len(b) for g, (_, b) in zip(gts, frames))
    plain = proposal_crops(engine, frames, cfg, False).boxes  # no rng (validation): nothing pasted
    assert [len(g) for g in plain] == [len(b) for _, b in frames]


def test_real_weight_falls_on_crops_of_the_frames_own_objects_only():
    # boxes 0, 1 are the frame's own, box 2 pasted; rows are crops
    iou = np.array([[0.6, 0.1, 0.0], [0.0, 0.2, 0.7], [0.0, 0.0, 0.0], [0.1, 0.3, 0.0]], np.float32)
    assert _weights(iou, 2, 0.25).tolist() == [0.25, 1.0, 1.0, 0.25]
    assert _weights(iou, 3, 0.5).tolist() == [0.5, 0.5, 1.0, 0.5]  # nothing pasted
    assert _weights(iou, 0, 0.5).tolist() == [1.0, 1.0, 1.0, 1.0]  # every box pasted
    paste = RescoreTrainConfig(per_frame=20, paste=3, paste_synthetic=1.0, real_weight=0.25)
    frames = [(f.image, f.boxes) for f in (synth_frame(s) for s in range(3))]
    got = proposal_crops(Engine("fast"), frames, paste, False, rng=np.random.default_rng(0))
    assert len(got.weights) == len(got.crops) and set(np.unique(got.weights).tolist()) == {0.25, 1.0}


def test_object_crops_by_hand():
    fg = np.zeros((100, 100), np.float32)
    fg[30:60, 20:50] = 1.0  # a 30 x 30 object
    cfg = RescoreTrainConfig(size=24, context=1.5)
    boxes = np.array([[20, 30, 50, 60], [60, 0, 90, 30]], np.float32)  # on it; off it
    on, off = _object_crops(fg, boxes, cfg)[0]
    # the crop is the box grown 1.5x (45 x 45 px): the object is its middle 2/3, 16 of the 24 pixels a side
    assert on.dtype == np.uint8 and on[12, 12] == 255 and on[0, 0] == 0 and on[23, 23] == 0
    assert abs(on.mean() / 255 - (16 * 16) / (24 * 24)) < 0.03
    assert off.max() == 0
    assert _object_crops(None, boxes, cfg) == []


def test_without_masks_there_are_no_object_crops_with_them_one_per_crop():
    frames = [(f.image, f.boxes) for f in (synth_frame(s) for s in range(3))]
    cfg = RescoreTrainConfig(per_frame=150, jitter=2, paste=2, paste_synthetic=1.0)
    engine = Engine("fast")
    plain = proposal_crops(engine, frames, cfg, True, rng=np.random.default_rng(0))
    assert plain.objects.shape == (0, cfg.size, cfg.size)
    masks = [np.zeros(im.shape, bool) for im, _ in frames]
    for m, (_, b) in zip(masks, frames):  # each frame's own objects: their boxes filled
        for x1, y1, x2, y2 in b.astype(int):
            m[y1:y2, x1:x2] = True
    before = [m.copy() for m in masks]
    got = proposal_crops(engine, frames, cfg, True, rng=np.random.default_rng(0), masks=masks)
    assert len(got.objects) == len(got.crops) and np.array_equal(got.crops, plain.crops)  # same draws
    assert all(np.array_equal(a, b) for a, b in zip(masks, before))  # pasted objects marked on a copy
    inside = clear = 0
    for f, (props, gt) in enumerate(zip(got.proposals, got.boxes)):  # the frames and their mirrors
        own = gt[: len(frames[f // 2][1])]  # the frame's own boxes come first: filled in its mask
        objs = got.objects[got.index == f]
        c, half = (props[:, :2] + props[:, 2:]) / 2, (props[:, 2:] - props[:, :2]) * 0.75
        seen = np.concatenate([c - half, c + half], 1)  # what each crop shows: its box grown 1.5x
        for p, g, o in zip(props, seen, objs):
            if len(gt) == 0 or box_iou(g[None], gt).max() == 0:  # sees no object: no object pixel
                assert o.max() == 0
                clear += 1
            elif ((own[:, :2] <= p[:2]) & (own[:, 2:] >= p[2:])).all(1).any():  # inside one: its middle
                assert o[cfg.size // 2, cfg.size // 2] == 255
                inside += 1
    assert inside > 5 and clear > 5


def test_mirrored_crops_see_the_mirrored_mask():
    image = np.full((120, 160), 40, np.uint8)
    image[40:70, 10:40] = 200  # one bright object on the left
    boxes = np.array([[10, 40, 40, 70]], np.float32)
    mask = np.zeros(image.shape, bool)
    mask[40:70, 10:40] = True
    cfg = RescoreTrainConfig(per_frame=30)
    got = proposal_crops(Engine("fast"), [(image, boxes)], cfg, True, masks=[mask])
    for view in (0, 1):  # the frame and its mirror: the object pixels follow the object in both
        sel = got.index == view
        best = np.argmax(got.iou[sel])
        assert got.iou[sel][best] > 0.5 and got.objects[sel][best].mean() > 80


def test_speckle_multiplies_half_the_crops_by_noise_of_mean_one():
    torch = pytest.importorskip("torch")
    from sonar_proposals.trainer.rescore_crops import speckled

    torch.manual_seed(0)
    x = torch.full((400, 1, 8, 8), 100.0)
    y = speckled(x, 4.0)
    changed = (y != x).flatten(1).any(1)
    assert 150 < int(changed.sum()) < 250  # half of 400
    assert torch.equal(y[~changed], x[~changed])
    noisy = y[changed] / 100.0
    assert abs(float(noisy.mean()) - 1.0) < 0.02 and abs(float(noisy.std()) - 0.5) < 0.03  # 1 / sqrt(4)
