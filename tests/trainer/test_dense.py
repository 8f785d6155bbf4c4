"""Dense targets and the dense training mode (trainer/dense.py)."""

import numpy as np
import pytest
from sonar_proposals.runtime.boxes import box_iou
from sonar_proposals.runtime.engine import decode_deltas
from sonar_proposals.runtime.model import DELTA_SCALE
from sonar_proposals.runtime.windows import WindowConfig
from sonar_proposals.trainer.dense import dense_targets
from sonar_proposals.trainer.targets import objectness

# One level, two shapes, stride 4, no padding: a 104x104 frame has (104/4 - 24 + 1) = 3 x 3 cells,
# cell (i, j) centred at (48 + 4j, 48 + 4i).
WIN = WindowConfig(receptive=96, stride=4, padding=0, scales=(1.0,), shapes=((40.0, 40.0), (20.0, 60.0)))


def test_hand_made_targets():
    box = np.array([[32.0, 32.0, 72.0, 72.0]], np.float32)  # exactly the 40x40 window of cell (1, 1)
    (t,) = dense_targets(box, 104, 104, WIN, pos_weight=5.0)
    assert t.target.shape == (2, 3, 3) and t.reg_target.shape == (4, 2, 3, 3)
    assert t.target[0, 1, 1] == 1.0 and t.weight[0, 1, 1] == 5.0
    # cell (1, 2): the 40x40 window shifted by 4 px: IoU 36*40 / (2*1600 - 1440) = 0.818 -> target 1
    assert t.target[0, 1, 2] == 1.0
    # the 20x60 window of cell (1, 1): IoU 800 / (1600 + 1200 - 800) = 0.4 -> eq. 2 gives 0.4
    assert t.target[1, 1, 1] == pytest.approx(0.4) and t.weight[1, 1, 1] == 1.0
    assert not t.reg_mask[1, 1, 1] and t.reg_mask[0, 1, 1]
    np.testing.assert_allclose(t.reg_target[:, 0, 1, 1], 0.0, atol=1e-6)  # the window is the box
    # cell (0, 0), 40x40: centred at (48, 48), box centre (52, 52): dx = 4 / 40 / 0.1 = 1
    np.testing.assert_allclose(t.reg_target[:, 0, 0, 0], [1.0, 1.0, 0.0, 0.0], atol=1e-5)


def test_targets_agree_with_eq2_and_decode_back_to_the_box():
    cfg = WindowConfig.grid(sizes=(24, 40), aspects=(0.5, 1.0, 2.0))
    boxes = np.array([[30.0, 40.0, 90.0, 75.0], [150.0, 200.0, 170.0, 260.0]], np.float32)
    levels = dense_targets(boxes, 300, 260, cfg)
    wins = cfg.all_windows(300, 260)
    best = box_iou(wins, boxes).max(1)
    flat = np.concatenate([t.target.reshape(-1) for t in levels])
    np.testing.assert_allclose(flat, objectness(best), atol=1e-6)
    mask = np.concatenate([t.reg_mask.reshape(-1) for t in levels])
    assert mask.sum() >= (best >= 0.5).sum() and np.all(mask[best >= 0.5])
    reg = np.concatenate([t.reg_target.reshape(4, -1) for t in levels], axis=1)[:, mask]
    raw = np.concatenate([cfg.level_windows(*cfg.map_size(300, 260, lv), lv).reshape(-1, 4)
                          for lv in range(len(cfg.scales))])[mask]  # fmt: skip
    anchors = np.stack([(raw[:, 0] + raw[:, 2]) / 2, (raw[:, 1] + raw[:, 3]) / 2, raw[:, 2] - raw[:, 0],
                        raw[:, 3] - raw[:, 1]])  # fmt: skip
    dec = decode_deltas(anchors, reg, DELTA_SCALE, (300, 260))
    assert box_iou(dec, boxes).max(1).min() > 0.999  # every regression target decodes to a box


def test_no_boxes_gives_all_zero_targets():
    for t in dense_targets(np.zeros((0, 4), np.float32), 104, 104, WIN):
        assert t.target.max() == 0 and not t.reg_mask.any() and np.all(t.weight == 1)


def test_dense_training_on_synthetic_frames(tmp_path, capsys):
    pytest.importorskip("torch")
    from sonar_proposals.export.checkpoint import load_checkpoint
    from sonar_proposals.trainer.train import main

    args = ["--synthetic", "4", "--arch", "fast", "--input", "dense", "--channels", "4,4,6,4", "--hidden", "6",
            "--windows", "grid21", "--lr", "0.01", "--frames-per-step", "2", "--out", str(tmp_path / "d")]  # fmt: skip
    assert main(args + ["--epochs", "2"]) == 0
    model, mcfg, wcfg, blob = load_checkpoint(tmp_path / "d" / "best.pt")
    assert mcfg.arch == "fast" and mcfg.box_deltas and mcfg.fc_hidden == 6 and wcfg.num_shapes == 21
    hist = blob["metrics"]["history"]
    assert hist[-1]["val_loss"] < hist[0]["val_loss"] or blob["metrics"]["best_epoch"] >= 1
    capsys.readouterr()
    assert main(args + ["--epochs", "3", "--resume"]) == 0
    assert "at epoch 2" in capsys.readouterr().err
    assert main(["--synthetic", "4", "--arch", "tiny", "--input", "dense", "--out", str(tmp_path / "x")]) == 2
