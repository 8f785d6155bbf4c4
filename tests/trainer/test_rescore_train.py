"""sonar-train-rescore (trainer/rescore_train.py, trainer/rescore_config.py) on synthetic frames and, for the
masks, real ones."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from sonar_proposals.export.rescore_network import load_rescorer  # noqa: E402
from sonar_proposals.trainer.rescore_train import main, mask_share, rerank_recall  # noqa: E402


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


def test_the_proposal_models_kernels_are_named_and_recorded(tmp_path, capsys):
    """A trial at load picks the kernels (runtime/loader.py), and the two give slightly different
    proposals: a run names the ones it used, and --layout fixes them."""
    for layout in ("plain", "blocked"):
        out = tmp_path / layout
        args = ["--synthetic", "4", "--epochs", "1", "--per-frame", "10", "--size", "8", "--channels", "4",
                "--hidden", "4", "--layout", layout, "--out", str(out)]  # fmt: skip
        assert main(args) == 0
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
    args = ["--synthetic", "6", "--epochs", "1", "--per-frame", "10", "--size", "8", "--channels", "4",
            "--hidden", "4", "--jitter", "3", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    err = capsys.readouterr().err
    m = [w for w in err.split(",") if "jittered boxes" in w]
    assert m and int(m[0].split("+")[1].split()[0]) > 0  # "... N train proposals + M jittered boxes"
    _, blob = load_rescorer(out / "best.pt")
    assert blob["training"]["config"]["jitter"] == 3


def test_no_size_cue_trains_a_rescorer_blind_to_the_boxs_size(tmp_path):
    from sonar_proposals.export.rescore_network import RescoreGraph

    for flags, blind in (([], False), (["--no-size-cue"], True)):
        out = tmp_path / f"rs{blind}"
        args = ["--synthetic", "8", "--epochs", "2", "--per-frame", "20", "--size", "8", "--channels", "4,4",
                "--hidden", "4", "--out", str(out), *flags]  # fmt: skip
        assert main(args) == 0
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


def test_mask_weight_is_checked_on_the_command_line(capsys):
    for args, flag in (
        (["--mask-weight", "1", "--synthetic", "4"], "--mask-weight"),
        (["--mask-weight", "-1"], "--mask-weight"),
        (["--mask-weight", "1", "--channels", "8"], "--mask-stage"),  # stage 2 of a one-stage rescorer
        (["--mask-weight", "1", "--mask-stage", "0"], "--mask-stage"),
        (["--mask-schedule", "linear"], "--mask-schedule"),  # no mask loss to schedule
    ):
        with pytest.raises(SystemExit) as e:
            main(args)
        assert e.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert err.startswith(f"sonar-train-rescore: error: {flag}")


def test_mask_weight_adds_a_loss_and_exports_the_same_rescorer(data_root, tmp_path):
    val = tmp_path / "val.txt"
    val.write_text("\n".join((data_root / "splits" / "val.txt").read_text().split()[:3]) + "\n")
    common = ["--data", str(data_root), "--max-frames", "3", "--val-split", str(val), "--epochs", "1",
              "--per-frame", "10", "--size", "8", "--channels", "4,4", "--hidden", "4", "--paste", "1",
              "--paste-synthetic", "1"]  # fmt: skip
    losses, keys = {}, {}
    for w, stage in (("0", "2"), ("1", "2"), ("1", "1")):
        out = tmp_path / f"rs{w}-{stage}"
        assert main([*common, "--mask-weight", w, "--mask-stage", stage, "--out", str(out)]) == 0
        net, blob = load_rescorer(out / "best.pt")
        assert blob["training"]["config"]["mask_weight"] == float(w)
        assert blob["training"]["config"]["mask_stage"] == int(stage)
        losses[w, stage] = json.loads((out / "history.json").read_text())[0]["train_loss"]
        keys[w, stage] = sorted(net.state_dict())
    assert (
        keys["0", "2"] == keys["1", "2"] == keys["1", "1"]
    )  # the object-pixel head is not part of the rescorer
    for stage in ("1", "2"):  # the extent's cross-entropy (about 0.3-0.7 at the start)
        assert losses["1", stage] > losses["0", "2"] + 0.1


def test_mask_share_by_hand():
    assert [mask_share(i, 4, "linear") for i in range(4)] == [1.0, 0.75, 0.5, 0.25]
    assert [mask_share(i, 4, "constant") for i in range(4)] == [1.0] * 4


def test_mask_schedule_linear_lowers_the_mask_loss_over_training(data_root, tmp_path, capsys):
    val = tmp_path / "val.txt"
    val.write_text("\n".join((data_root / "splits" / "val.txt").read_text().split()[:3]) + "\n")
    common = ["--data", str(data_root), "--max-frames", "3", "--val-split", str(val), "--epochs", "1",
              "--per-frame", "10", "--size", "8", "--channels", "4,4", "--hidden", "4",
              "--batch-size", "16", "--lr", "0"]  # fmt: skip
    losses = {}
    for name, extra in (
        ("none", []),
        ("constant", ["--mask-weight", "1"]),
        ("linear", ["--mask-weight", "1", "--mask-schedule", "linear"]),
    ):
        out = tmp_path / name
        assert main([*common, *extra, "--out", str(out)]) == 0
        losses[name] = json.loads((out / "history.json").read_text())[0]["train_loss"]
        assert load_rescorer(out / "best.pt")[1]["training"]["config"]["mask_schedule"] == (
            "linear" if name == "linear" else "constant"
        )
    # lr 0: the same network every step, so the runs differ only by the mask loss's weight: 1 every
    # step, or 1, 0.75, 0.5, ... (the mean of the steps' weights, about half, not measured exactly)
    excess_constant = losses["constant"] - losses["none"]
    excess_linear = losses["linear"] - losses["none"]
    assert 0.3 < excess_linear / excess_constant < 0.8
    with pytest.raises(SystemExit) as e:
        main(["--mask-schedule", "cosine"])
    assert e.value.code == 2
    assert "--mask-schedule" in capsys.readouterr().err.strip().splitlines()[-1]
