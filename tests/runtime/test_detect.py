import json

import numpy as np
from sonar_proposals.runtime.detect import main
from sonar_proposals.runtime.png import write_png
from sonar_proposals.runtime.synth import synth_frame


def _folder(tmp_path, n=2):
    d = tmp_path / "imgs"
    d.mkdir()
    for i in range(n):
        write_png(d / f"frame-{i}.png", synth_frame(i).image)
    return d


def test_json_lines_format(tmp_path, capsys):
    d = _folder(tmp_path)
    out = tmp_path / "p.jsonl"
    assert main(["--images", str(d), "--top-k", "7", "--out", str(out)]) == 0
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert [x["image"] for x in lines] == ["frame-0", "frame-1"]
    for rec in lines:
        assert set(rec) == {"image", "width", "height", "proposals"}
        assert rec["width"] == 320 and rec["height"] == 480 and len(rec["proposals"]) == 7
        props = np.array(rec["proposals"])
        assert props.shape == (7, 5)
        assert np.all(props[:, 2:4] > 0)  # COCO w, h
        assert np.all(props[:, 0] + props[:, 2] <= 320 + 0.01) and np.all(np.diff(props[:, 4]) <= 0)


def test_list_threshold_and_bad_image(tmp_path, capsys):
    d = _folder(tmp_path)
    (d / "broken.png").write_bytes(b"not a png")
    lst = tmp_path / "list.txt"
    lst.write_text("frame-1\nbroken\n")
    assert main(["--images", str(d), "--list", str(lst), "--threshold", "0.0", "--nms", "0.3"]) == 1
    cap = capsys.readouterr()
    recs = [json.loads(x) for x in cap.out.splitlines()]
    assert recs[0]["image"] == "frame-1" and len(recs[0]["proposals"]) > 0
    assert recs[1] == {"image": "broken", "error": recs[1]["error"]} and "not a PNG" in recs[1]["error"]
    assert "broken.png: not a PNG file" in cap.err


def test_missing_folder_and_model(tmp_path, capsys):
    assert main(["--images", str(tmp_path / "nope")]) == 2
    d = _folder(tmp_path, 1)
    assert main(["--images", str(d), "--model", str(tmp_path / "m.onnx")]) == 2
    assert "model file not found" in capsys.readouterr().err
