"""Online hard-cell mining for --input frames (trainer/hard.py)."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from sonar_proposals.export.networks import ModelConfig, build_model, feature_cell_logits  # noqa: E402
from sonar_proposals.runtime.boxes import box_iou  # noqa: E402
from sonar_proposals.runtime.windows import WindowConfig  # noqa: E402
from sonar_proposals.trainer.hard import dense_head_logits, hard_cells, target_maps  # noqa: E402
from sonar_proposals.trainer.targets import frame_ious, objectness  # noqa: E402
from sonar_proposals.trainer.train import main  # noqa: E402


def _model(k=3, seed=0):
    torch.manual_seed(seed)
    cfg = ModelConfig(arch="fast", num_outputs=k, channels=(4, 4, 4, 2), fc_hidden=5)
    return build_model(cfg).eval()


def test_target_maps_are_eq2_of_each_windows_best_iou():
    cfg = WindowConfig.grid(sizes=(24, 40), aspects=(0.5, 1.0))
    boxes = np.array([[30.0, 40.0, 90.0, 75.0], [150.0, 200.0, 170.0, 260.0]], np.float32)
    maps = target_maps(frame_ious(boxes, 300, 260, cfg))
    best = box_iou(cfg.all_windows(300, 260), boxes).max(1)
    np.testing.assert_allclose(np.concatenate([m.reshape(-1) for m in maps]), objectness(best), atol=1e-6)
    empty = target_maps(frame_ious(np.zeros((0, 4), np.float32), 300, 260, cfg))
    assert all(m.shape == t.shape and not m.any() for m, t in zip(empty, maps))


def test_dense_head_matches_the_per_cell_head():
    model = _model()
    z = torch.randn(1, 2, 30, 28)  # rows 30 - 23 = 7, cols 5
    dense = dense_head_logits(model, z)
    assert dense.shape == (3, 7, 5)
    rows, cols = torch.tensor([0, 3, 6]), torch.tensor([0, 2, 4])
    per_cell = feature_cell_logits(model, z, rows, cols)  # (3, K)
    torch.testing.assert_close(dense[:, rows, cols].T, per_cell, atol=1e-5, rtol=1e-5)


def test_hard_cells_are_the_worst_cells_by_a_loop():
    model = _model(seed=1)
    rng = np.random.default_rng(0)
    feats = {0: torch.randn(1, 2, 30, 28), 1: torch.randn(1, 2, 26, 25)}  # 7x5 and 3x2 cells
    targets = [rng.random((3, 7, 5)).astype(np.float32), rng.random((3, 3, 2)).astype(np.float32)]
    taken = {(0, 1, 1), (1, 2, 0)}
    lv, r, c, t = hard_cells(model, feats, targets, taken, 6)
    errs = {}
    with torch.no_grad():
        for level, z in feats.items():
            p = torch.sigmoid(dense_head_logits(model, z)).numpy()
            for i in range(p.shape[1]):
                for j in range(p.shape[2]):
                    if (level, i, j) not in taken:
                        errs[(level, i, j)] = float(((p[:, i, j] - targets[level][:, i, j]) ** 2).sum())
    want = set(sorted(errs, key=errs.get, reverse=True)[:6])
    got = set(zip(lv.tolist(), r.tolist(), c.tolist()))
    assert got == want and not got & taken
    for k, key in enumerate(zip(lv.tolist(), r.tolist(), c.tolist())):
        np.testing.assert_array_equal(t[k], targets[key[0]][:, key[1], key[2]])


def test_hard_cells_edge_cases():
    model = _model()
    feats = {0: torch.randn(1, 2, 24, 25)}  # 1x2 cells
    targets = [np.zeros((3, 1, 2), np.float32)]
    assert hard_cells(model, feats, targets, set(), 0)[3] is None
    lv, r, c, t = hard_cells(model, feats, targets, {(0, 0, 0)}, 10)  # only one cell left
    assert (lv.tolist(), r.tolist(), c.tolist()) == ([0], [0], [1]) and t.shape == (1, 3)
    assert hard_cells(model, feats, targets, {(0, 0, 0), (0, 0, 1)}, 4)[3] is None
    with pytest.raises(ValueError, match=r"level 0: head map .* vs targets"):
        hard_cells(model, feats, [np.zeros((3, 2, 2), np.float32)], set(), 1)


def test_training_with_hard_cells_trains_more_cells(tmp_path, capsys):
    common = ["--synthetic", "6", "--arch", "fast", "--channels", "4,4,4,2", "--hidden", "4"]
    common += ["--epochs", "1", "--max-positives", "8"]
    assert main(common + ["--out", str(tmp_path / "a")]) == 0
    assert main(common + ["--out", str(tmp_path / "b"), "--hard-cells", "5", "--keep-epochs"]) == 0
    capsys.readouterr()
    cells = [int((tmp_path / d / "history.csv").read_text().splitlines()[1].split(",")[3]) for d in "ab"]
    assert cells[1] == cells[0] + 6 * 5
    assert (tmp_path / "b" / "epoch1.pt").is_file() and not (tmp_path / "a" / "epoch1.pt").exists()


def test_hard_cells_need_the_fast_frames_mode(tmp_path, capsys):
    assert main(["--synthetic", "4", "--hard-cells", "4", "--out", str(tmp_path / "t")]) == 2
    assert "--hard-cells goes with --input frames --arch fast" in capsys.readouterr().err


def test_init_warm_starts_from_a_checkpoint(tmp_path, capsys):
    common = ["--synthetic", "4", "--arch", "fast", "--channels", "4,4,4,2", "--hidden", "4"]
    common += ["--epochs", "1", "--max-positives", "8"]
    assert main(common + ["--out", str(tmp_path / "a")]) == 0
    trained = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert main(common + ["--out", str(tmp_path / "b"), "--init", str(tmp_path / "a" / "best.pt")]) == 0
    cap = capsys.readouterr()
    assert "initialised from" in cap.err
    warm = json.loads(cap.out.strip().splitlines()[-1])
    # same val cells, same weights: the warm start begins where the first run ended
    assert warm["initial_val_loss"] == pytest.approx(trained["best_val_loss"], rel=1e-5)
    assert warm["initial_val_loss"] < trained["initial_val_loss"]


def test_levels_without_cells_are_skipped():
    model = _model()
    feats = {0: torch.randn(1, 2, 26, 25), 1: torch.randn(1, 2, 6, 6)}  # level 1: smaller than the head
    targets = [np.zeros((3, 3, 2), np.float32), np.zeros((3, 0, 0), np.float32)]
    lv, r, c, t = hard_cells(model, feats, targets, set(), 4)
    assert set(lv.tolist()) == {0} and t.shape == (4, 3)
    assert hard_cells(model, {1: feats[1]}, targets, set(), 4)[3] is None
