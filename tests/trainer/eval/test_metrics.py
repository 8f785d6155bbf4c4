import numpy as np
from sonar_proposals.trainer.eval.metrics import (
    NEVER,
    first_hit,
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
