"""sonar-train-rescore (trainer/rescore_train.py, trainer/rescore_config.py) on synthetic frames."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from sonar_proposals.export.rescore_network import load_rescorer  # noqa: E402
from sonar_proposals.trainer.rescore_train import main, rerank_recall  # noqa: E402


def _small(frames: int, epochs: int, per_frame: int, channels: str, out) -> list[str]:
    """A rescorer of 8x8 crops, hidden 4, on ``frames`` synthetic frames."""
    args = ["--synthetic", str(frames), "--epochs", str(epochs), "--per-frame", str(per_frame)]
    return args + ["--size", "8", "--channels", channels, "--hidden", "4", "--out", str(out)]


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
    assert main(_small(8, 2, 20, "4,4", out)) == 0
    cap = capsys.readouterr()
    res = json.loads(cap.out.strip().splitlines()[-1])
    assert res["epochs"] == 2 and "first stage val recall" in cap.err
    net, blob = load_rescorer(out / "best.pt")
    assert net.cfg.size == 8 and blob["training"]["source"] == "synthetic"
    assert len(json.loads((out / "history.json").read_text())) == 2


def test_the_proposal_models_kernels_are_named_and_recorded(tmp_path, capsys):
    """A trial at load picks the kernels (runtime/loader.py), and the two give slightly different
    proposals: a run names the ones it used, and --layout fixes them."""
    for layout in ("plain", "blocked"):
        out = tmp_path / layout
        assert main([*_small(4, 1, 10, "4", out), "--layout", layout]) == 0
        assert f"({layout} kernels)" in capsys.readouterr().err
        _, blob = load_rescorer(out / "best.pt")
        assert (
            blob["training"]["proposal_layout"] == layout and blob["training"]["config"]["layout"] == layout
        )
    with pytest.raises(SystemExit):
        main(["--layout", "nchwc"])


def test_missing_model_is_one_line_exit_2(tmp_path, capsys):
    assert (
        main(["--synthetic", "4", "--model", str(tmp_path / "none.onnx"), "--out", str(tmp_path / "o")]) == 2
    )
    assert "model file not found" in capsys.readouterr().err


def test_jitter_adds_delta_only_samples(tmp_path, capsys):
    out = tmp_path / "rs"
    assert main([*_small(6, 1, 10, "4", out), "--jitter", "3"]) == 0
    err = capsys.readouterr().err
    m = [w for w in err.split(",") if "jittered boxes" in w]
    assert m and int(m[0].split("+")[1].split()[0]) > 0  # "... N train proposals + M jittered boxes"
    _, blob = load_rescorer(out / "best.pt")
    assert blob["training"]["config"]["jitter"] == 3


def test_no_size_cue_trains_a_rescorer_blind_to_the_boxs_size(tmp_path):
    from sonar_proposals.export.rescore_network import RescoreGraph

    for flags, blind in (([], False), (["--no-size-cue"], True)):
        out = tmp_path / f"rs{blind}"
        assert main([*_small(8, 2, 20, "4,4", out), *flags]) == 0
        net, blob = load_rescorer(out / "last.pt")
        assert blob["training"]["config"]["size_cue"] is not blind
        w = net.fc.weight.detach()[:, -3:]  # the extras: log w, log h, first-stage logit
        assert bool((w[:, :2] == 0).all()) is blind and bool((w[:, 2] != 0).any())
        graph = RescoreGraph(net, blob["normalization"]["mean"], blob["normalization"]["std"]).eval()
        crops = torch.rand(5, 1, 8, 8) * 255
        small, large = torch.zeros(5, 3), torch.zeros(5, 3)
        large[:, :2] = 2.0  # the same crops as boxes e^2 times wider and taller
        with torch.no_grad():
            same = torch.equal(graph(crops, small)[0], graph(crops, large)[0])
        assert same is blind
