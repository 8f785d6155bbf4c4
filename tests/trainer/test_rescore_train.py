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


def test_jittered_boxes_stay_near_their_box_and_inside_the_frame():
    from sonar_proposals.runtime.boxes import box_iou
    from sonar_proposals.trainer.rescore import jittered

    gt = np.array([[10, 20, 50, 100], [0, 0, 30, 30]], np.float32)
    rng = np.random.default_rng(0)
    j = jittered(gt, 200, (120, 60), rng)
    assert j.dtype == np.float32 and 380 <= len(j) <= 400  # 2 x 200, a few too thin dropped
    assert j[:, 0].min() >= 0 and j[:, 1].min() >= 0 and j[:, 2].max() <= 60 and j[:, 3].max() <= 120
    best = box_iou(j, gt).max(1)
    assert np.median(best) > 0.6 and (best > 0.3).mean() > 0.95  # sd 0.1 of the side, 0.2 in log size
    assert jittered(gt, 0, (120, 60), rng).shape == (0, 4)
    assert jittered(np.zeros((0, 4), np.float32), 3, (120, 60), rng).shape == (0, 4)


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


def test_paste_adds_objects_to_the_training_frames_only():
    from sonar_proposals.runtime.engine import Engine
    from sonar_proposals.runtime.synth import synth_frame
    from sonar_proposals.trainer.rescore import RescoreTrainConfig, proposal_crops

    frames = [(f.image, f.boxes) for f in (synth_frame(s) for s in range(4))]
    own = sum(len(b) for _, b in frames)
    engine = Engine("fast")
    cfg = RescoreTrainConfig(per_frame=20, paste=3, paste_synthetic=1.0)
    rng = np.random.default_rng(0)
    *_, gts, _ = proposal_crops(engine, frames, cfg, False, rng=rng)
    assert sum(len(g) for g in gts) > own  # 0-3 made objects per frame
    assert all(len(g) >= len(b) for g, (_, b) in zip(gts, frames))
    *_, plain, _ = proposal_crops(engine, frames, cfg, False)  # no rng (validation): nothing pasted
    assert [len(g) for g in plain] == [len(b) for _, b in frames]


def test_real_weight_falls_on_crops_of_the_frames_own_objects_only():
    from sonar_proposals.runtime.engine import Engine
    from sonar_proposals.runtime.synth import synth_frame
    from sonar_proposals.trainer.rescore import RescoreTrainConfig, _weights, proposal_crops

    # boxes 0, 1 are the frame's own, box 2 pasted; rows are crops
    iou = np.array([[0.6, 0.1, 0.0], [0.0, 0.2, 0.7], [0.0, 0.0, 0.0], [0.1, 0.3, 0.0]], np.float32)
    assert _weights(iou, 2, 0.25).tolist() == [0.25, 1.0, 1.0, 0.25]
    assert _weights(iou, 3, 0.5).tolist() == [0.5, 0.5, 1.0, 0.5]  # nothing pasted
    assert _weights(iou, 0, 0.5).tolist() == [1.0, 1.0, 1.0, 1.0]  # every box pasted
    paste = RescoreTrainConfig(per_frame=20, paste=3, paste_synthetic=1.0, real_weight=0.25)
    frames = [(f.image, f.boxes) for f in (synth_frame(s) for s in range(3))]
    crops, *_, w = proposal_crops(Engine("fast"), frames, paste, False, rng=np.random.default_rng(0))
    assert len(w) == len(crops) and set(np.unique(w).tolist()) == {0.25, 1.0}


def test_no_size_cue_trains_a_rescorer_blind_to_the_boxs_size(tmp_path):
    from sonar_proposals.export.rescore import RescoreGraph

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
