import numpy as np
import pytest
from sonar_proposals.runtime.boxes import box_iou, nms, xywh_to_xyxy, xyxy_to_xywh


def test_iou_hand_computed():
    a = np.array([[0, 0, 10, 10]], np.float32)
    b = np.array([[5, 0, 15, 10], [0, 0, 10, 10], [20, 20, 30, 30], [0, 0, 5, 5]], np.float32)
    # overlap 50 / union 150; identical; disjoint; contained 25 / 100
    np.testing.assert_allclose(box_iou(a, b), [[1 / 3, 1.0, 0.0, 0.25]], rtol=1e-6)
    assert box_iou(a, b).dtype == np.float32 and box_iou(b, a).shape == (4, 1)


def test_iou_touching_and_degenerate():
    a = np.array([[0, 0, 10, 10], [3, 3, 3, 3]], np.float32)
    b = np.array([[10, 0, 20, 10]], np.float32)
    np.testing.assert_array_equal(box_iou(a, b), [[0.0], [0.0]])


def test_empty_in_empty_out():
    assert box_iou(np.zeros((0, 4)), np.zeros((3, 4))).shape == (0, 3)
    assert box_iou(np.zeros((2, 4)), []).shape == (2, 0)
    k = nms(np.zeros((0, 4)), np.zeros(0), 0.5)
    assert k.dtype == np.int64 and k.shape == (0,)


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("thr", [0.0, 0.3, 0.5, 0.8, 1.0])
def test_nms_matches_reference(reference_nms, seed, thr):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 120))
    xy = rng.uniform(0, 100, (n, 2))
    wh = rng.uniform(1, 40, (n, 2))
    boxes = np.concatenate([xy, xy + wh], 1).astype(np.float32)
    scores = rng.choice(np.linspace(0, 1, 15), n).astype(np.float32)  # ties on purpose
    got = nms(boxes, scores, thr)
    assert got.dtype == np.int64
    assert got.tolist() == reference_nms(boxes.tolist(), scores.tolist(), thr)
    assert np.all(np.diff(scores[got]) <= 0)
    lim = nms(boxes, scores, thr, max_output=3)
    assert lim.tolist() == got[:3].tolist()


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("block", [8, 64])
def test_nms_over_many_sorted_chunks_matches_reference(reference_nms, seed, block):
    """Enough boxes that the score order is built in several chunks (4 x block, then 4x more each),
    with ties across chunk boundaries."""
    rng = np.random.default_rng(100 + seed)
    n = 3000
    xy = rng.uniform(0, 400, (n, 2))
    wh = rng.uniform(2, 30, (n, 2))
    boxes = np.concatenate([xy, xy + wh], 1).astype(np.float32)
    scores = rng.choice(np.linspace(0, 1, 40), n).astype(np.float32)
    want = reference_nms(boxes.tolist(), scores.tolist(), 0.3)
    assert nms(boxes, scores, 0.3, block=block).tolist() == want
    for k in (1, 7, block * 5, len(want)):
        assert nms(boxes, scores, 0.3, max_output=k, block=block).tolist() == want[:k]


def test_nms_rejects_bad_input():
    with pytest.raises(ValueError, match="2 boxes but 3 scores"):
        nms(np.zeros((2, 4)), np.zeros(3), 0.5)
    with pytest.raises(ValueError, match=r"must be in \[0, 1\]"):
        nms(np.zeros((2, 4)), np.zeros(2), 1.5)
    with pytest.raises(ValueError, match=r"shape \(N, 4\)"):
        box_iou(np.zeros((2, 3)), np.zeros((1, 4)))


def test_xywh_round_trip():
    b = np.array([[1, 2, 11, 22]], np.float32)
    np.testing.assert_array_equal(xyxy_to_xywh(b), [[1, 2, 10, 20]])
    np.testing.assert_array_equal(xywh_to_xyxy(xyxy_to_xywh(b)), b)
