import numpy as np
from sonar_proposals.trainer.eval.metrics import (
    AR_IOUS,
    NEVER,
    average_recall,
    first_hit,
    first_hits,
    hit_scores,
    log_ks,
    proposals_needed,
    recall_at_k,
    threshold_curve,
)


def test_first_hit_and_recall_hand_made():
    gt = np.array([[0, 0, 10, 10], [20, 20, 30, 30], [50, 50, 60, 60]], np.float32)
    props = np.array([[100, 100, 110, 110], [21, 21, 31, 31], [0, 0, 10, 12], [50, 50, 80, 80]], np.float32)
    # IoU: box0 vs props[2] = 100/120 = 0.83; box1 vs props[1] = 81/119 = 0.68; box2 vs props[3] = 100/900
    r = first_hit(gt, props, 0.5)
    assert r.tolist() == [2, 1, NEVER]
    np.testing.assert_allclose(recall_at_k(r, [1, 2, 3, 100]), [0, 1 / 3, 2 / 3, 2 / 3])
    assert first_hit(gt, props, 0.7).tolist() == [2, NEVER, NEVER]
    assert first_hit(gt, np.zeros((0, 4)), 0.5).tolist() == [NEVER] * 3
    assert first_hit(np.zeros((0, 4)), props).shape == (0,)


def test_threshold_curve_hand_made():
    gt = np.array([[0, 0, 10, 10], [20, 20, 30, 30]], np.float32)
    props = np.array([[0, 0, 10, 10], [20, 20, 30, 30], [0, 0, 10, 11]], np.float32)
    scores = np.array([0.9, 0.3, 0.95])
    h = hit_scores(gt, props, scores, 0.5)
    np.testing.assert_allclose(h, [0.95, 0.3])
    rec, cnt = threshold_curve(h, [scores], [0.2, 0.5, 0.96])
    np.testing.assert_allclose(rec, [1.0, 0.5, 0.0])
    np.testing.assert_allclose(cnt, [3, 2, 0])


def test_ks_and_needed():
    ks = log_ks(1000)
    assert ks[0] == 1 and ks[-1] == 1000 and np.all(np.diff(ks) > 0)
    rec = np.array([0.1, 0.5, 0.9, 0.9])
    assert proposals_needed(np.array([1, 10, 100, 1000]), rec) == 100


def test_average_recall_hand_made():
    gt = np.array([[0, 0, 10, 10], [20, 20, 30, 30], [50, 50, 60, 60]], np.float32)
    props = np.array([[100, 100, 110, 110], [21, 21, 31, 31], [0, 0, 10, 12], [50, 50, 80, 80]], np.float32)
    # box0 vs props[2]: IoU 100/120 = 0.833, a hit at 0.50 ... 0.80 (7 of 10 thresholds), rank 2;
    # box1 vs props[1]: IoU 81/119 = 0.681, a hit at 0.50 ... 0.65 (4 of 10), rank 1; box2: never.
    assert AR_IOUS == (0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95)
    r = first_hits(gt, props)
    assert r.shape == (10, 3)
    assert r[:, 0].tolist() == [2] * 7 + [NEVER] * 3
    assert r[:, 1].tolist() == [1] * 4 + [NEVER] * 6
    assert (r[:, 2] == NEVER).all()
    # AR@1 = 0; AR@2: box1 at 4 thresholds, (4 / 3) / 10; AR@3 and beyond: (7 + 4) / 30
    np.testing.assert_allclose(average_recall(r, [1, 2, 3, 100]), [0, 4 / 30, 11 / 30, 11 / 30])
    assert np.isnan(average_recall(first_hits(np.zeros((0, 4)), props), [1])).all()
    assert (first_hits(gt, np.zeros((0, 4))) == NEVER).all()
