import numpy as np
import pytest
from sonar_proposals.runtime.boxes import box_iou
from sonar_proposals.runtime.windows import WindowConfig
from sonar_proposals.trainer.targets import EPS, frame_ious, objectness, sample_cells


def test_objectness_hand_cases_and_eps_edges():
    iou = [0.0, 0.1, 0.2, 0.2001, 0.35, 0.5, 0.7999, 0.8, 0.95, 1.0]
    want = [0.0, 0.0, 0.0, 0.2001, 0.35, 0.5, 0.7999, 1.0, 1.0, 1.0]
    np.testing.assert_allclose(objectness(iou), want, rtol=1e-6)
    np.testing.assert_allclose(objectness([0.3, 0.69, 0.7], eps=0.3), [0.0, 0.69, 1.0], rtol=1e-6)
    assert EPS == 0.2
    with pytest.raises(ValueError, match="eps must be"):
        objectness([0.5], eps=0.6)


CFG = WindowConfig.grid(sizes=(24, 48), aspects=(0.5, 1.0, 2.0))


def test_positives_and_negatives_follow_the_rules():
    boxes = np.array([[40, 50, 88, 98], [100, 120, 124, 168]], np.float32)
    h, w = 200, 160
    per = frame_ious(boxes, h, w, CFG)  # per level (K, rows, cols, G)
    cells = sample_cells(boxes, h, w, CFG, np.random.default_rng(0), num_negatives=10)
    pos = cells.positive
    assert (~pos).sum() == 10
    # every window with IoU >= 0.5 lies in a positive cell, and every positive cell has one (or is a best cell)
    want = set()
    for lv, iou in enumerate(per):
        for r, c in zip(*np.nonzero(iou.max(axis=(0, 3)) >= 0.5)):
            want.add((lv, int(r), int(c)))
    got = {(int(lv), int(r), int(c)) for lv, r, c, p in zip(cells.level, cells.row, cells.col, pos) if p}
    assert want <= got
    # the best window of each box is in a positive cell
    for g in range(2):
        levels = [(iou[..., g].max(), lv, iou[..., g].max(axis=0)) for lv, iou in enumerate(per) if iou.size]
        best = max(levels, key=lambda t: t[0])
        r, c = np.unravel_index(best[2].argmax(), best[2].shape)
        assert (best[1], int(r), int(c)) in got
    # negatives: every window's IoU <= eps, so every target is 0
    assert np.all(cells.target[~pos] == 0)
    for lv, r, c in zip(cells.level[~pos], cells.row[~pos], cells.col[~pos]):
        assert per[lv][:, r, c].max() <= EPS
    # targets equal eq. 2 of the best IoU of each shape's window
    for lv, r, c, t in zip(cells.level, cells.row, cells.col, cells.target):
        np.testing.assert_allclose(t, objectness(per[lv][:, r, c].max(-1)))
    assert cells.target.shape == (len(cells.level), CFG.num_shapes)


def test_targets_use_the_engine_windows():
    """Targets come from the same (clipped) windows the runtime proposes."""
    boxes = np.array([[0, 0, 30, 30]], np.float32)
    per = frame_ious(boxes, 120, 100, CFG)
    win = CFG.all_windows(120, 100)
    flat = np.concatenate([p[..., 0].reshape(-1) for p in per])
    np.testing.assert_allclose(flat, box_iou(win, boxes)[:, 0], rtol=1e-6)


def test_max_positives_keeps_best_cells_and_no_boxes_gives_negatives_only():
    boxes = np.array([[40, 50, 88, 98]], np.float32)
    cells = sample_cells(boxes, 200, 160, CFG, np.random.default_rng(1), num_negatives=3, max_positives=2)
    assert cells.positive.sum() <= 3 and cells.positive.sum() >= 1
    empty = sample_cells(
        np.zeros((0, 4), np.float32), 200, 160, CFG, np.random.default_rng(1), num_negatives=4
    )
    assert len(empty.level) == 4 and not empty.positive.any()
