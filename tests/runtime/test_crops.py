"""Proposal crops and the rescorer's inputs (runtime/crops.py), re-ranking (runtime/rescore.py)."""

import numpy as np
import pytest
from sonar_proposals.runtime.contract import rescore_extras
from sonar_proposals.runtime.crops import crop_boxes
from sonar_proposals.runtime.rescore import rerank


def _reference_crop(image, box, size, context):
    """Loop version of crop_boxes: each output pixel averages 2x2 nearest samples, 0 outside."""
    h, w = image.shape
    x1, y1, x2, y2 = (float(v) for v in box)
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    bw, bh = max(x2 - x1, 1.0) * context, max(y2 - y1, 1.0) * context
    out = np.zeros((size, size))
    for i in range(size):
        for j in range(size):
            acc = 0.0
            for di in range(2):
                for dj in range(2):
                    ty = (2 * i + di + 0.5) / (2 * size)
                    tx = (2 * j + dj + 0.5) / (2 * size)
                    y = int(np.floor(np.float32(cy - bh / 2 + ty * bh)))
                    x = int(np.floor(np.float32(cx - bw / 2 + tx * bw)))
                    acc += image[y, x] if 0 <= y < h and 0 <= x < w else 0.0
            out[i, j] = acc / 4
    return out


def test_hand_made_crop():
    im = np.arange(20 * 30, dtype=np.float32).reshape(20, 30)
    # Whole frame, 2x2 crop: samples at x = 3, 11, 18, 26 and y = 2, 7, 12, 17.
    got = crop_boxes(im, np.array([[0, 0, 30, 20]]), size=2, context=1.0)
    top = [(63 + 71 + 213 + 221) / 4, (78 + 86 + 228 + 236) / 4]  # rows y = 2, 7
    bottom = [(363 + 371 + 513 + 521) / 4, (378 + 386 + 528 + 536) / 4]  # rows y = 12, 17
    want = [top, bottom]
    np.testing.assert_allclose(got[0], want)
    # Half of the box left of the frame: those samples read 0.
    got = crop_boxes(im, np.array([[-10, 0, 20, 20]]), size=2, context=1.0)
    # x samples at floor(-6.25, 1.25, 8.75, 16.25) = -7, 1, 8, 16: the first output column averages
    # two samples outside (0) and rows 2, 7 at x = 1.
    assert got[0, 0, 0] == pytest.approx((0 + 61 + 0 + 211) / 4)
    np.testing.assert_allclose(got[0], _reference_crop(im, [-10, 0, 20, 20], 2, 1.0))


@pytest.mark.parametrize("seed", range(4))
def test_crops_match_a_loop_reference(seed):
    rng = np.random.default_rng(seed)
    im = rng.integers(0, 256, (60, 45)).astype(np.float32)
    xy = rng.uniform(-20, 60, (6, 2))
    wh = rng.uniform(0.5, 50, (6, 2))
    boxes = np.concatenate([xy, xy + wh], 1).astype(np.float32)
    got = crop_boxes(im, boxes, size=8, context=1.5)
    assert got.shape == (6, 8, 8) and got.dtype == np.float32
    for b, g in zip(boxes, got):
        np.testing.assert_allclose(g, _reference_crop(im, b, 8, 1.5), atol=1e-4)


def test_crop_edge_cases():
    im = np.ones((10, 10), np.float32)
    assert crop_boxes(im, np.zeros((0, 4), np.float32)).shape == (0, 24, 24)
    far = crop_boxes(im, np.array([[100, 100, 120, 130]], np.float32), size=4)
    assert not far.any()  # entirely outside the frame: all zeros
    with pytest.raises(ValueError, match="image must be 2-D"):
        crop_boxes(np.ones((2, 10, 10)), np.zeros((1, 4)))
    with pytest.raises(ValueError, match="size must be >= 1 and context > 0"):
        crop_boxes(im, np.zeros((1, 4)), size=0)


def test_rescore_extras():
    boxes = np.array([[0, 0, 96, 48], [10, 10, 10, 10]], np.float32)  # the second is empty: side 1
    ex = rescore_extras(boxes, np.array([0.5, 0.0], np.float32))
    np.testing.assert_allclose(ex[0], [0.0, np.log(0.5), 0.0], atol=1e-6)
    np.testing.assert_allclose(ex[1], [np.log(1 / 96), np.log(1 / 96), np.log(1e-4 / (1 - 1e-4))], rtol=1e-4)
    with pytest.raises(ValueError, match="2 boxes but 1 scores"):
        rescore_extras(boxes, np.array([0.5]))


def test_rerank_hand_made():
    boxes = np.arange(20, dtype=np.float32).reshape(5, 4)
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.5], np.float32)
    b, s = rerank(boxes, scores, np.array([0.2, 0.65, 0.4], np.float32), keep=None)
    np.testing.assert_array_equal(b[:, 0], [4, 8, 0, 12, 16])  # rescored 1, 2, 0, then the old tail
    np.testing.assert_allclose(s, [0.65, 0.4, 0.2, 0.2, 0.2])  # tail capped: the list stays sorted
    b, s = rerank(boxes, scores, np.array([0.2, 0.2], np.float32), keep=3)  # ties keep the old order
    np.testing.assert_array_equal(b[:, 0], [0, 4, 8])
    np.testing.assert_allclose(s, [0.2, 0.2, 0.2])
    b, s = rerank(boxes, scores, np.zeros(0, np.float32), keep=2)
    np.testing.assert_array_equal(b, boxes[:2])
    np.testing.assert_array_equal(s, scores[:2])


def test_rerank_with_refined_boxes_demotes_duplicates():
    boxes = np.array([[0, 0, 10, 10], [50, 50, 60, 60], [0, 0, 11, 10], [90, 90, 99, 99]], np.float32)
    scores = np.array([0.9, 0.8, 0.7, 0.6], np.float32)
    refined = boxes[:3].copy()
    refined[1] = [1, 0, 11, 10]  # refinement moved the second onto the first object
    b, s = rerank(boxes, scores, np.array([0.5, 0.7, 0.6], np.float32), None, refined, nms_iou=0.5)
    # by new score: 1 (0.7), 2 (0.6), 0 (0.5); 2 and 0 overlap 1 by IoU > 0.5: demoted after the head's
    # survivors, then the old tail; scores are the running minimum
    np.testing.assert_array_equal(b, [refined[1], refined[2], refined[0], boxes[3]])
    np.testing.assert_allclose(s, [0.7, 0.6, 0.5, 0.5])
    b, _ = rerank(boxes, scores, np.array([0.5, 0.7, 0.6], np.float32), 2, refined, nms_iou=0.95)
    np.testing.assert_array_equal(b, [refined[1], refined[2]])  # nothing suppressed at 0.95
