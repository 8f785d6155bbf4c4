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


def test_resume_continues_from_last_epoch_as_if_never_stopped(tmp_path, capsys):
    """Stopped after epoch 1 and resumed, a run ends with the weights of one that ran both epochs at
    once: last.pt restores the optimiser and both generators."""
    out = str(tmp_path / "r")
    assert main(SMALL + ["--epochs", "1", "--out", out]) == 0
    capsys.readouterr()
    assert main(SMALL + ["--epochs", "2", "--out", out, "--resume"]) == 0
    cap = capsys.readouterr()
    assert "resumed from" in cap.err and "at epoch 1" in cap.err
    res = json.loads(cap.out.strip().splitlines()[-1])
    assert res["epochs"] == 2
    assert main(SMALL + ["--epochs", "2", "--out", str(tmp_path / "straight")]) == 0
    resumed = load_checkpoint(tmp_path / "r" / "last.pt")[0].state_dict()
    straight = load_checkpoint(tmp_path / "straight" / "last.pt")[0].state_dict()
    assert all(torch.equal(resumed[k], straight[k]) for k in straight)


def test_resume_reads_an_old_last_pt_unless_it_pasted_cut_outs(tmp_path, capsys):
    """A last.pt of an earlier version records the made share (paste_synthetic): 1 resumes; another
    share with objects pasted (cut-outs, which no longer exist) is one line naming the file."""
    out = tmp_path / "r"
    assert main(SMALL + ["--epochs", "1", "--out", str(out)]) == 0
    blob = torch.load(out / "last.pt", weights_only=False)
    assert "paste_made" not in blob["training"]["config"]
    for share, rc in ((1.0, 0), (0.5, 2)):
        blob["training"]["config"].update(paste=2, paste_synthetic=share)
        torch.save(blob, out / "last.pt")
        capsys.readouterr()
        assert main(SMALL + ["--epochs", "1", "--out", str(out), "--resume"]) == rc
    err = capsys.readouterr().err.strip()
    assert err == (
        f"sonar-train: error: {out / 'last.pt'}: paste_synthetic 0.5 with paste 2: made by cut-out "
        "objects, which no longer exist (their code is at commit 648cba9)"
    )


def test_bad_data_folder_is_one_line_exit_2(tmp_path, capsys):
    assert main(["--data", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert "not a data folder" in capsys.readouterr().err


def test_fast_with_default_flags_trains(tmp_path, capsys):
    """``sonar-train --arch fast`` with its defaults (input frames) works: one epoch, a few frames."""
    out = tmp_path / "fast"
    assert main(["--arch", "fast", "--synthetic", "4", "--epochs", "1", "--out", str(out)]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["epochs"] == 1
    _, mcfg, wcfg, blob = load_checkpoint(out / "last.pt")
    assert (mcfg.arch, mcfg.channels, mcfg.fc_hidden, mcfg.num_outputs) == ("fast", (12, 12, 24, 8), 16, 21)
    assert "box_deltas" not in blob["model_config"] and blob["training"]["config"]["input"] == "frames"


def test_window_stride_that_the_model_cannot_compute_is_refused(tmp_path, capsys):
    win = tmp_path / "w.json"
    win.write_text('{"receptive": 96, "stride": 8, "padding": 24, "scales": [1.0], "shapes": [[96, 96]]}')
    args = ["--synthetic", "4", "--epochs", "1", "--windows", str(win), "--out", str(tmp_path / "o")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("sonar-train: error: ") and "stride 8" in err and "downsampling 4" in err
    assert len(err.splitlines()) == 1


def test_separable_head_warm_started_from_a_full_head(tmp_path, capsys):
    """``--head separable --rank R --init full.pt``: narrowed backbone and SVD head from a full-head fast
    checkpoint; the first validation loss is that of the factorised model, and training goes on."""
    base = ["--arch", "fast", "--synthetic", "4", "--epochs", "1", "--hidden", "8"]
    full = tmp_path / "full"
    assert main(base + ["--channels", "8,8,8,4", "--out", str(full)]) == 0
    capsys.readouterr()
    sep = tmp_path / "sep"
    args = ["--channels", "6,6,8,4", "--head", "separable", "--rank", "4", "--init", str(full / "last.pt")]
    assert main(base + args + ["--out", str(sep)]) == 0
    assert "initialised from" in capsys.readouterr().err
    model, mcfg, _, _ = load_checkpoint(sep / "last.pt")
    assert (mcfg.head, mcfg.rank, mcfg.channels) == ("separable", 4, (6, 6, 8, 4))
    assert tuple(model.vertical.weight.shape) == (4, 4, 24, 1)
    # a full head of other width cannot be factorised into this one
    assert main(base + args[:6] + ["--hidden", "6", "--init", str(full / "last.pt"), "--out", str(sep)]) == 2
    assert "head size" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parse_args(["--arch", "fast", "--head", "separable"])  # no --rank


def test_smooth_trains_from_unsmoothed_weights_and_is_recorded(tmp_path, capsys):
    """``--smooth SIGMA --init plain.pt``: the same weights (smoothing stores none), the first
    validation loss that of the smoothed model, the checkpoint's configuration saying so; a sigma out
    of range is one line."""
    base = ["--arch", "fast", "--synthetic", "4", "--epochs", "1", "--hidden", "8", "--channels", "6,6,8,4"]
    plain = train(parse_args(base + ["--out", str(tmp_path / "plain")]))
    again = train(
        parse_args(base + ["--init", str(tmp_path / "plain" / "best.pt"), "--out", str(tmp_path / "p")])
    )
    init = ["--smooth", "0.7", "--init", str(tmp_path / "plain" / "best.pt"), "--out", str(tmp_path / "s")]
    smooth = train(parse_args(base + init))
    assert again["initial_val_loss"] == pytest.approx(plain["best_val_loss"])  # the weights as they were
    assert smooth["initial_val_loss"] != pytest.approx(plain["best_val_loss"], rel=1e-4)  # seeing it smoothed
    _, mcfg, _, blob = load_checkpoint(tmp_path / "s" / "last.pt")
    assert mcfg.smooth == 0.7 and blob["model_config"]["smooth"] == 0.7
    capsys.readouterr()
    assert main(base + ["--smooth", "5", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "smooth must be a sigma of 0..3.0 pixels" in err


def test_paste_needs_real_frames(tmp_path, capsys):
    assert main(["--arch", "fast", "--synthetic", "4", "--paste", "2", "--out", str(tmp_path / "o")]) == 2
    assert "--paste goes with --input frames on the watertank data" in capsys.readouterr().err
