import json

import pytest

torch = pytest.importorskip("torch")

from sonar_proposals.export.checkpoint import load_checkpoint  # noqa: E402
from sonar_proposals.trainer.train import main, parse_args, train  # noqa: E402

SMALL = [
    "--synthetic",
    "12",
    "--channels",
    "8,8,8,8",
    "--windows",
    "grid21",
    "--lr",
    "0.003",
    "--max-positives",
    "16",
]


def test_training_on_synthetic_frames_lowers_val_loss(tmp_path):
    cfg = parse_args(SMALL + ["--epochs", "3", "--patience", "5", "--out", str(tmp_path / "run")])
    res = train(cfg)
    assert res["best_val_loss"] < res["initial_val_loss"] * 0.9
    model, mcfg, wcfg, blob = load_checkpoint(tmp_path / "run" / "best.pt")
    assert mcfg.channels == (8, 8, 8, 8) and mcfg.num_outputs == wcfg.num_shapes == 21
    assert blob["training"]["source"] == "synthetic" and blob["metrics"]["val_loss"] == res["best_val_loss"]
    assert set(blob["normalization"]) == {"mean", "std"}
    assert (tmp_path / "run" / "history.csv").read_text().startswith("epoch,train_loss,val_loss")


def test_resume_continues_from_last_epoch(tmp_path, capsys):
    out = str(tmp_path / "r")
    assert main(SMALL + ["--epochs", "1", "--out", out]) == 0
    capsys.readouterr()
    assert main(SMALL + ["--epochs", "2", "--out", out, "--resume"]) == 0
    cap = capsys.readouterr()
    assert "resumed from" in cap.err and "at epoch 1" in cap.err
    res = json.loads(cap.out.strip().splitlines()[-1])
    assert res["epochs"] == 2


def test_bad_data_folder_is_one_line_exit_2(tmp_path, capsys):
    assert main(["--data", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert "not a data folder" in capsys.readouterr().err
