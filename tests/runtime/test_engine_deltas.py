"""Box deltas in the engine: the encode/decode round trip, clipping, and the block NMS's exactness."""

import numpy as np
import pytest
from sonar_proposals.runtime.boxes import box_iou, nms
from sonar_proposals.runtime.engine import MAX_LOG_SCALE, decode_deltas, encode_deltas, window_anchors
from sonar_proposals.runtime.model import DELTA_SCALE
from sonar_proposals.runtime.windows import WindowConfig


def test_hand_made_round_trip():
    anchors = np.array([[50.0], [60.0], [20.0], [40.0]], np.float32)  # cx, cy, w, h
    box = np.array([[45.0, 50.0, 65.0, 90.0]], np.float32)  # centre (55, 70), 20 x 40
    d = encode_deltas(anchors, box, DELTA_SCALE)
    # dx = (55 - 50) / 20 / 0.1 = 2.5, dy = (70 - 60) / 40 / 0.1 = 2.5, dw = log(1) = 0, dh = 0
    np.testing.assert_allclose(d[:, 0], [2.5, 2.5, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(decode_deltas(anchors, d, DELTA_SCALE, (480, 320)), box, atol=1e-4)
    twice = np.array([[40.0, 20.0, 60.0, 100.0]], np.float32)  # same centre as the anchor, 2x taller
    d2 = encode_deltas(anchors, twice, DELTA_SCALE)
    np.testing.assert_allclose(d2[:, 0], [0.0, 0.0, 0.0, np.log(2.0) / 0.2], atol=1e-6)


def test_random_round_trip_and_zero_deltas_are_the_windows():
    rng = np.random.default_rng(0)
    n = 200
    anchors = np.stack([rng.uniform(150, 250, n), rng.uniform(150, 400, n), rng.uniform(10, 80, n),
                        rng.uniform(10, 80, n)]).astype(np.float32)  # fmt: skip
    cx, cy = anchors[0] + rng.uniform(-5, 5, n), anchors[1] + rng.uniform(-5, 5, n)
    w, h = anchors[2] * rng.uniform(0.5, 2, n), anchors[3] * rng.uniform(0.5, 2, n)
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1).astype(np.float32)
    back = decode_deltas(anchors, encode_deltas(anchors, boxes), DELTA_SCALE, (10_000, 10_000))
    np.testing.assert_allclose(back, boxes, atol=1e-3)
    zero = decode_deltas(anchors, np.zeros((4, n), np.float32), DELTA_SCALE, (10_000, 10_000))
    a = anchors
    np.testing.assert_allclose(zero, np.stack([a[0] - a[2] / 2, a[1] - a[3] / 2, a[0] + a[2] / 2, a[1] + a[3] / 2], 1),
                               atol=1e-4)  # fmt: skip


def test_decoded_boxes_are_clipped_clamped_and_never_empty():
    anchors = np.array([[10.0, 100.0], [10.0, 100.0], [20.0, 20.0], [20.0, 20.0]], np.float32)
    deltas = np.array([[-100.0, 0.0], [0.0, 0.0], [0.0, 50.0], [0.0, -50.0]], np.float32)
    fallback = np.array([[0.0, 0.0, 20.0, 20.0], [90.0, 90.0, 110.0, 110.0]], np.float32)
    out = decode_deltas(anchors, deltas, DELTA_SCALE, (200, 150), fallback)
    np.testing.assert_allclose(out[0], fallback[0])  # moved out of the frame: the clipped window
    w = out[1, 2] - out[1, 0]
    h = out[1, 3] - out[1, 1]
    half = 10 * np.exp(MAX_LOG_SCALE)
    assert w == pytest.approx(min(100 + half, 150) - (100 - half), rel=1e-4)  # clamped, then clipped
    assert h == pytest.approx(20 * np.exp(-MAX_LOG_SCALE), rel=1e-4)
    assert np.all(out[:, 0] >= 0) and np.all(out[:, 2] <= 150) and np.all(out[:, 3] <= 200)


def test_window_anchors_match_the_window_table():
    cfg = WindowConfig.grid(sizes=(24, 40), aspects=(0.5, 1.0, 2.0))
    a = window_anchors(cfg, 300, 260)
    win = np.concatenate(
        [cfg.level_windows(*cfg.map_size(300, 260, lv), lv).reshape(-1, 4) for lv in range(len(cfg.scales))]
    )
    assert a.shape == (4, cfg.all_windows(300, 260).shape[0])
    np.testing.assert_allclose(a[2], win[:, 2] - win[:, 0], atol=1e-4)
    np.testing.assert_allclose(a[0], (win[:, 0] + win[:, 2]) / 2, atol=1e-4)


def _greedy(boxes, scores, thr, k):
    order = np.argsort(-scores, kind="stable")
    keep = []
    for i in order:
        if len(keep) == k:
            break
        if not keep or box_iou(boxes[[i]], boxes[keep]).max() <= thr:
            keep.append(i)
    return np.asarray(keep, np.int64)


@pytest.mark.parametrize("seed, thr, k, block", [(0, 0.5, 50, 7), (1, 0.3, None, 16), (2, 0.8, 300, 128),
                                                  (3, 0.0, 20, 5), (4, 0.6, 100, 1)])  # fmt: skip
def test_block_nms_is_greedy_nms(seed, thr, k, block):
    rng = np.random.default_rng(seed)
    n = 400
    xy = rng.uniform(0, 200, (n, 2))
    wh = rng.uniform(5, 60, (n, 2))
    boxes = np.concatenate([xy, xy + wh], 1).astype(np.float32)
    scores = rng.integers(0, 50, n).astype(np.float32)  # many ties
    got = nms(boxes, scores, thr, max_output=k, block=block)
    np.testing.assert_array_equal(got, _greedy(boxes, scores, thr, n if k is None else k))
