"""sonar-train-rescore on synthetic frames (trainer/rescore.py)."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from sonar_proposals.export.rescore import load_rescorer  # noqa: E402
from sonar_proposals.trainer.rescore import main, rerank_recall  # noqa: E402


def test_rerank_recall_by_hand():
    gt = [np.array([[0, 0, 10, 10]], np.float32)]
    props = [np.array([[50, 50, 60, 60], [0, 0, 10, 10], [20, 20, 30, 30]], np.float32)]
    index = np.zeros(3, np.int64)
    assert rerank_recall(np.array([0.9, 0.1, 0.5]), index, props, gt, rerank=3, ks=(1, 2)) == [0.0, 0.0]
    assert rerank_recall(np.array([0.1, 0.9, 0.5]), index, props, gt, rerank=3, ks=(1, 2)) == [1.0, 1.0]
    # only the first proposal is re-ranked: the hit stays second
    assert rerank_recall(np.array([0.1, 0.9, 0.5]), index, props, gt, rerank=1, ks=(1, 2)) == [0.0, 1.0]


def test_training_on_synthetic_frames_writes_a_loadable_rescorer(tmp_path, capsys):
    out = tmp_path / "rs"
    args = ["--synthetic", "8", "--epochs", "2", "--per-frame", "20", "--size", "8", "--channels", "4,4",
            "--hidden", "4", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    cap = capsys.readouterr()
    res = json.loads(cap.out.strip().splitlines()[-1])
    assert res["epochs"] == 2 and "first stage val recall" in cap.err
    net, blob = load_rescorer(out / "best.pt")
    assert net.cfg.size == 8 and blob["training"]["source"] == "synthetic"
    assert len(json.loads((out / "history.json").read_text())) == 2


def test_missing_model_is_one_line_exit_2(tmp_path, capsys):
    assert (
        main(["--synthetic", "4", "--model", str(tmp_path / "none.onnx"), "--out", str(tmp_path / "o")]) == 2
    )
    assert "model file not found" in capsys.readouterr().err
