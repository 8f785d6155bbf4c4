import csv
import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from sonar_proposals.runtime.engine import Engine
from sonar_proposals.runtime.loader import read_metadata
from sonar_proposals.runtime.png import write_png
from sonar_proposals.runtime.synth import synth_frame
from sonar_proposals.trainer.eval.evaluate import main, model_config, parse_args

pytest.importorskip("matplotlib")


@pytest.fixture()
def synth_data(tmp_path):
    root = tmp_path / "data"
    for d in ("images", "boxes", "splits"):
        (root / d).mkdir(parents=True)
    names = []
    for i in range(3):
        f = synth_frame(100 + i)
        name = f"s{i}"
        names.append(name)
        write_png(root / "images" / f"{name}.png", f.image)
        objs = "".join(
            f"<object><name>{'Can' if k % 2 else 'Wall'}</name><bndbox><x>{b[0]:.0f}</x><y>{b[1]:.0f}</y>"
            f"<w>{b[2] - b[0]:.0f}</w><h>{b[3] - b[1]:.0f}</h></bndbox></object>"
            for k, b in enumerate(f.boxes)
        )
        (root / "boxes" / f"{name}.xml").write_text(f"<annotation>{objs}</annotation>")
    (root / "splits" / "val.txt").write_text("\n".join(names) + "\n")
    return root


def test_eval_writes_csv_plot_and_table(synth_data, tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(["--data", str(synth_data), "--out", str(out), "--kmax", "200"]) == 0
    rows = list(csv.DictReader(open(out / "recall_k_FCN.csv")))
    ks = [int(r["k"]) for r in rows]
    rec = [float(r["meanRecall"]) for r in rows]
    assert ks[0] == 1 and ks[-1] == 200 and all(np.diff(rec) >= 0)  # recall never falls with k
    thr = list(csv.DictReader(open(out / "recall_threshold_FCN.csv")))
    assert set(thr[0]) == {"threshold", "meanRecall", "meanNumProposals"}
    counts = [float(r["meanNumProposals"]) for r in thr]
    assert all(np.diff(counts) <= 0)  # higher threshold, fewer proposals
    assert (out / "recall_vs_k.png").stat().st_size > 1000
    table = (out / "table1.md").read_text()
    assert "| FCN |" in table and "@10" in table
    classes = {r["class"] for r in csv.DictReader(open(out / "per_class.csv"))}
    assert classes <= {"Can", "Wall"} and classes


def test_eval_of_detections_matches_hand_made(synth_data, tmp_path):
    """A sonar-detect file with the ground truth itself as the first proposal gives recall 1 at k=1."""
    det = tmp_path / "gt.jsonl"
    with open(det, "w") as fh:
        for i in range(3):
            r = ET.parse(synth_data / "boxes" / f"s{i}.xml").getroot()
            props = [[float(o.findtext(f"bndbox/{t}")) for t in "xywh"] + [0.9] for o in r.findall("object")]
            fh.write(json.dumps({"image": f"s{i}", "width": 320, "height": 480, "proposals": props}) + "\n")
    out = tmp_path / "ev2"
    assert (
        main(["--data", str(synth_data), "--detections", f"GT={det}", "--out", str(out), "--kmax", "10"]) == 0
    )
    rows = list(csv.DictReader(open(out / "recall_k_GT.csv")))
    assert float(rows[-1]["meanRecall"]) == 1.0
    assert float(rows[-1]["recall_iou0.7"]) == 1.0 and float(rows[-1]["AR"]) == 1.0  # exact boxes
    table = (out / "table1.md").read_text()
    assert "| GT | 1.000 |" in table.split("Tight boxes")[1] and "AR@100" in table
    per_class = list(csv.DictReader(open(out / "per_class.csv")))
    assert all(float(r["AR@10"]) == 1.0 and float(r["recall0.7@10"]) == 1.0 for r in per_class)
    assert (out / "tight_vs_k.png").stat().st_size > 1000


def test_defaults_come_from_the_model():
    """No flags: the bundled model's metadata (NMS 0.5, pre-NMS 20000, rescore 100, min_side 320), kmax
    proposals."""
    engine = Engine()
    meta = read_metadata(engine.info.path).defaults
    assert meta == {"top_k": 100, "nms_iou": 0.5, "pre_nms": 20000, "rescore": 100, "min_side": 320}
    cfg = model_config(engine, parse_args([]))
    assert cfg == engine.default_config(top_k=1000)
    assert (cfg.top_k, cfg.nms_iou, cfg.pre_nms, cfg.rescore, cfg.threshold) == (1000, 0.5, 20000, 100, None)
    flags = model_config(
        engine,
        parse_args(
            ["--nms", "0.8", "--pre-nms", "6000", "--rescore", "0", "--kmax", "50", "--min-side", "0"]
        ),
    )
    assert (flags.top_k, flags.nms_iou, flags.pre_nms, flags.rescore, flags.min_side) == (
        50,
        0.8,
        6000,
        0,
        None,
    )


def test_table_names_the_settings_and_errors_are_one_line(synth_data, tmp_path, capsys):
    out = tmp_path / "ev3"
    assert main(["--data", str(synth_data), "--out", str(out), "--kmax", "20", "--max-frames", "1"]) == 0
    assert "FCN: NMS 0.5, pre-NMS 20000, rescore 100" in (out / "table1.md").read_text()
    capsys.readouterr()
    assert main(["--data", str(tmp_path / "nowhere"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sonar-eval: error: ") and err.count("\n") == 1
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"proposals": []}\n')
    assert main(["--data", str(synth_data), "--detections", f"X={bad}", "--out", str(out)]) == 2
    assert "bad.jsonl:1: not a sonar-detect line" in capsys.readouterr().err


def test_precision_flag_reaches_each_models_engine(capsys):
    from sonar_proposals.trainer.eval.evaluate import _ModelMethod

    assert parse_args([]).precision == "auto"
    for precision in ("fp32", "int8"):
        m = _ModelMethod("tiny", parse_args(["--model", "tiny", "--precision", precision]))
        assert m.engine.info.precision == precision
    with pytest.raises(SystemExit):
        parse_args(["--precision", "int4"])
    assert "invalid choice: 'int4'" in capsys.readouterr().err
