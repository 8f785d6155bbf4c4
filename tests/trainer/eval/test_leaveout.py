"""sonar-leave-out (trainer/eval/leaveout.py) on a tiny synthetic data folder."""

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import sonar_proposals.runtime as runtime_pkg  # noqa: E402
from sonar_proposals.export import cli as export_cli  # noqa: E402
from sonar_proposals.runtime.engine import Engine  # noqa: E402
from sonar_proposals.trainer import rescore_train as rescore  # noqa: E402
from sonar_proposals.trainer import train  # noqa: E402
from sonar_proposals.trainer.data import load_split  # noqa: E402
from sonar_proposals.trainer.eval.folds import reference_names  # noqa: E402
from sonar_proposals.trainer.eval.leaveout import main, model_steps  # noqa: E402
from sonar_proposals.trainer.eval.leaveout_config import parse_args  # noqa: E402
from sonar_proposals.trainer.eval.leaveout_report import KS, rank_boxes, read_ranks  # noqa: E402
from sonar_proposals.trainer.eval.metrics import first_hit, recall_at_k  # noqa: E402

BUNDLED = Path(runtime_pkg.__file__).parent / "models"


def test_steps_are_the_published_recipe(tmp_path):
    """Without overrides the four steps are the published folds' (their cards; test_leaveout_recipe.py)."""
    cfg = parse_args([])
    assert (cfg.epochs, cfg.rescore_epochs, cfg.hold, cfg.folds) == (16, 8, 100, ())
    steps = model_steps(tmp_path / "fold-2", "reference", 2, cfg)
    assert [p for p, _ in steps] == ["sonar-train", "export-onnx", "sonar-train-rescore", "export-onnx"]
    t = train.parse_args(steps[0][1])
    assert (t.arch, t.channels, t.hidden, t.input, t.hard_cells) == (
        "fast",
        (12, 12, 24, 4),
        16,
        "frames",
        64,
    )
    assert (t.epochs, t.patience, t.lr, t.seed, t.model_id) == (16, 6, 0.001, 0, "leaveout-f2-ref")
    assert t.train_split == str(tmp_path / "fold-2" / "reference" / "train.txt") and t.data is None
    assert t.paste == 2 and not hasattr(t, "paste_made")
    e1 = export_cli.parse_args(steps[1][1])
    assert e1.checkpoint.endswith("stage1/last.pt") and e1.default_pre_nms == 20000
    r = rescore.parse_args(steps[2][1])
    assert (r.channels, r.hidden, r.jitter, r.epochs, r.rerank, r.pre_nms, r.layout) == (
        (8, 16, 16),
        64,
        8,
        8,
        100,
        20000,
        "blocked",
    )
    assert (r.paste, r.size_cue, r.seed) == (2, False, 0) and not hasattr(r, "paste_made")
    assert r.model == str(tmp_path / "fold-2" / "reference" / "stage1.onnx")
    e2 = export_cli.parse_args(steps[3][1])
    assert e2.output == str(tmp_path / "fold-2" / "reference.onnx")
    assert e2.rescorer.endswith("rescore/best.pt") and e2.check
    assert (e2.default_rescore, e2.default_nms, e2.default_top_k, e2.default_pre_nms) == (
        100,
        0.5,
        100,
        20000,
    )


def test_settings_and_command_name_every_recipe_choice(tmp_path):
    from sonar_proposals.trainer.eval.leaveout_config import SETTINGS, fold_settings, leaveout_command

    plain = parse_args([])
    assert fold_settings(1, plain) == {
        "withheld": ["Bottle", "Tire"],
        **dict(zip(SETTINGS, ("train", 16, 8, 100, 0, 0, 2, False, "fast"))),
    }
    assert leaveout_command(1, plain) == "sonar-leave-out --fold 1  # runs these:"
    cfg = parse_args(["--paste", "0", "--train-seed", "3", "--size-cue", "--rescorer-recipe", "fast-hard-v2"])
    settings = fold_settings(1, cfg)
    assert (settings["paste"], settings["train_seed"], settings["size_cue"]) == (0, 3, True)
    assert settings["rescorer_recipe"] == "fast-hard-v2"
    assert leaveout_command(1, cfg) == (
        "sonar-leave-out --fold 1 --train-seed 3 --paste 0 --size-cue --rescorer-recipe fast-hard-v2  # runs these:"
    )
    for kind in ("model", "reference"):
        steps = model_steps(tmp_path / "fold-1", kind, 1, cfg)
        first, second = train.parse_args(steps[0][1]), rescore.parse_args(steps[2][1])
        assert (first.paste, first.seed) == (second.paste, second.seed) == (0, 3)
        assert "--size-cue" not in steps[0][1] and "--no-size-cue" not in steps[0][1]
        assert second.size_cue and (second.channels, second.hidden, second.jitter) == ((8, 12, 12), 16, 0)
    assert "--seed" not in model_steps(tmp_path / "fold-1", "model", 1, plain)[0][1]


def test_errors_are_one_line_exit_2(tiny_data, tmp_path, capsys):
    assert main(["--fold", "4", "--data", str(tiny_data)]) == 2
    assert capsys.readouterr().err == "sonar-leave-out: error: --fold 4: folds are 1 to 3\n"
    assert main(["--data", str(tmp_path / "nowhere"), "--plan"]) == 2
    assert "not a data folder" in capsys.readouterr().err
    out = tmp_path / "lo"
    assert main(["--data", str(tiny_data), "--out", str(out), "--score-only", "--fold", "2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sonar-leave-out: error: ") and "fold-2/fold.json: cannot read" in err
    assert err.count("\n") == 1
    # fold 2 (Can, Hook, Propeller, Valve) leaves 3 of the 8 frames: not more than 100 to hold out
    assert main(["--data", str(tiny_data), "--out", str(out), "--fold", "2"]) == 2
    assert "fold 2: 3 training frames left, not more than --hold 100" in capsys.readouterr().err


def test_plan_prints_the_folds(tiny_data, capsys):
    assert main(["--data", str(tiny_data), "--plan"]) == 0
    text = capsys.readouterr().out
    assert "| 1 | Bottle, Tire | 2 | 6 | 2 |" in text and "| Tire | 1 | Can |" in text


def test_scoring_a_bundled_model_matches_the_metrics(tiny_data, tmp_path):
    """--score-only on a fold folder holding the bundled models: the withheld and seen recall are those
    of metrics.first_hit on Engine.propose at the model's defaults with top-k 300."""
    fd = tmp_path / "lo" / "fold-1"
    fd.mkdir(parents=True)
    for name in ("fast.onnx", "fast.rescore.onnx", "tiny.onnx", "tiny.rescore.onnx"):
        shutil.copyfile(BUNDLED / name, fd / name)
    fold = {"withheld": ["Bottle", "Tire"], "model": "fast.onnx", "reference": "tiny.onnx"}
    (fd / "fold.json").write_text(json.dumps(fold))
    (fd / "run.json").write_text(json.dumps({"settings": {"hold": 2, "seed": 0}, "frames": 6, "removed": 2}))
    assert main(["--data", str(tiny_data), "--out", str(tmp_path / "lo"), "--fold", "1", "--score-only"]) == 0
    samples = load_split(tiny_data, "val")
    rows = {(r["fold"], r["group"], r["iou"]): r for r in csv.DictReader(open(fd.parent / "leaveout.csv"))}
    for label, group, held in (
        ("fast", "withheld", True),
        ("tiny", "reference seen", False),
        ("fast", "seen", False),
    ):
        engine = Engine(BUNDLED / f"{label}.onnx", precision="fp32")  # the copies have no int8 variant
        for iou in (0.5, 0.7):
            ranks = []
            for s in samples:
                gt = s.boxes[[(lab in fold["withheld"]) == held for lab in s.labels]]
                ranks.append(
                    first_hit(gt, engine.propose(s.image, engine.default_config(top_k=300)).boxes, iou)
                )
            want = recall_at_k(np.concatenate(ranks), KS)
            row = rows[("1", group, str(iou))]
            assert int(row["boxes"]) == sum(len(r) for r in ranks) == (2 if held else 4)
            np.testing.assert_allclose([float(row[f"recall@{k}"]) for k in KS], want, atol=1e-5)
    assert rows[("mean", "withheld", "0.5")]["recall@50"] == rows[("1", "withheld", "0.5")]["recall@50"]
    card = (fd / "README.md").read_text()
    assert (
        card.startswith("# Leave-classes-out fold 1: Bottle, Tire withheld")
        and "| 1 | Bottle, Tire | 6 |" in card
    )


def test_smoke_run_trains_scores_publishes_and_resumes(tiny_data, tmp_path, capsys):
    out, pub = tmp_path / "lo", tmp_path / "models"
    args = ["--data", str(tiny_data), "--out", str(out), "--fold", "1", "--epochs", "1"]
    args += ["--rescore-epochs", "1", "--hold", "2"]  # and the published recipe: pasted objects, ...
    assert main([*args, "--publish", str(pub)]) == 0
    fd = out / "fold-1"
    fold = json.loads((fd / "fold.json").read_text())
    assert fold == {"withheld": ["Bottle", "Tire"], "model": "model.onnx", "reference": "reference.onnx"}
    # The model never sees t1 (Bottle) or t4 (Tire); the last 2 of its frames are its hold-out.
    assert (fd / "model" / "train.txt").read_text().split() == ["t0", "t2", "t3", "t5"]
    assert (fd / "model" / "hold.txt").read_text().split() == ["t6", "t7"]
    ref = (fd / "reference" / "train.txt").read_text().split() + (
        fd / "reference" / "hold.txt"
    ).read_text().split()
    assert ref == reference_names([f"t{i}" for i in range(8)], 6, [0, 1])
    samples = load_split(tiny_data, "val")
    ranks = read_ranks(fd / "ranks.csv")
    for kind, mid in (("model", "leaveout-f1"), ("reference", "leaveout-f1-ref")):
        engine = Engine(pub / "fold-1" / fold[kind])  # the published copy loads with its rescorer
        assert engine.model_id == f"{mid}+{mid}-rescore" and engine.second is not None
        cfg = engine.default_config()
        assert (cfg.top_k, cfg.nms_iou, cfg.pre_nms, cfg.rescore) == (100, 0.5, 20000, 100)
        direct = rank_boxes(engine, samples)
        for iou in (0.5, 0.7):
            np.testing.assert_array_equal(getattr(ranks, kind)[iou], direct[iou])
    assert ranks.labels == ("Bottle", "Can", "Tire", "Chain", "Hook", "Wall")
    assert json.loads((pub / "fold-1" / "fold.json").read_text()) == fold
    card = (pub / "fold-1" / "README.md").read_text()
    assert "Bottle, Tire withheld" in card and "`leaveout-f1-ref+leaveout-f1-ref-rescore`" in card
    assert (
        f"sonar-leave-out --fold 1 --data {tiny_data} --out {out} --epochs 1 --rescore-epochs 1 --hold 2 "
        " # runs these:" in card
    )
    assert "with 0-2 made objects (generic ellipses" in card
    assert "--paste 2 --no-size-cue --epochs 1" in card and "--paste-made" not in card  # the rescorer's step
    assert json.loads((fd / "run.json").read_text())["settings"]["paste"] == 2
    table = (out / "leaveout.md").read_text()
    assert "| 1 | Bottle, Tire | 6 |" in table and "| mean |" in table
    assert (out / "leaveout.png").stat().st_size > 1000
    assert {r["class"] for r in csv.DictReader(open(out / "per_class.csv"))} == {
        "Bottle",
        "Can",
        "Tire",
        "Chain",
        "Hook",
        "Wall",
    }
    # Again: no step runs (each announces itself on stderr), nothing is written again, nor when run.json
    # records the made share of an earlier version (1: made objects, the only ones); a share of cut-out
    # objects is one line naming run.json; other settings without --force are refused.
    made = [fd / "model.onnx", fd / "ranks.csv", fd / "model" / "stage1" / "last.pt", fd / "run.json"]
    stamps = [p.stat().st_mtime_ns for p in made]
    capsys.readouterr()
    assert main(args) == 0
    assert "fold 1 " not in capsys.readouterr().err and [p.stat().st_mtime_ns for p in made] == stamps
    info = json.loads((fd / "run.json").read_text())
    assert "paste_made" not in info["settings"]
    for share in (1.0, 0.5):
        info["settings"]["paste_synthetic"] = share
        (fd / "run.json").write_text(json.dumps(info))
        assert main(args) == (0 if share == 1 else 2)
        err = capsys.readouterr().err
        assert "fold 1 " not in err and (fd / "model.onnx").stat().st_mtime_ns == stamps[0]
    assert (
        err.count("\n") == 1 and "fold-1/run.json: paste_synthetic 0.5 with paste 2: made by cut-out" in err
    )
    info["settings"]["paste_synthetic"] = 1.0
    (fd / "run.json").write_text(json.dumps(info))
    assert main([*args[:-1], "3"]) == 2  # --hold 3
    assert "fold-1/run.json: made with other settings" in capsys.readouterr().err
    assert main([*args, "--paste", "0"]) == 2  # without the pasting
    assert "fold-1/run.json: made with other settings" in capsys.readouterr().err


def test_bad_rescorer_recipe_and_paste_are_refused():
    from sonar_proposals.runtime.errors import ConfigError
    from sonar_proposals.trainer.eval.leaveout_config import LeaveOutConfig

    with pytest.raises(ConfigError, match="--rescorer-recipe 'big': one of fast, fast-hard-v2"):
        LeaveOutConfig(rescorer_recipe="big")
    with pytest.raises(ConfigError, match="--paste -1: a count >= 0"):
        parse_args(["--paste", "-1"])
    with pytest.raises(SystemExit):  # made objects are the only ones: no share to give
        parse_args(["--paste-made", "1"])
