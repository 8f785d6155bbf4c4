import json
from pathlib import Path

import numpy as np
import pytest
from sonar_proposals.protocol import FanGeometry
from sonar_proposals.runtime.detect import main, proposals_json
from sonar_proposals.runtime.engine import Engine
from sonar_proposals.runtime.png import write_png
from sonar_proposals.runtime.ros2.messages import Header, encode_image
from sonar_proposals.runtime.ros2.msgtypes import IMAGE, PROJECTED_SONAR_IMAGE
from sonar_proposals.runtime.sources.aris import aris_fan, open_aris
from sonar_proposals.runtime.sources.bag_write import STORAGES, aris_sonar_messages, write_bag
from sonar_proposals.runtime.sources.frames import ArisFrames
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


def test_two_threads_give_the_same_lines_in_the_same_order(tmp_path, capsys):
    d = _folder(tmp_path, 5)
    (d / "frame-2.png").write_bytes(b"not a png")  # an error line keeps its place too
    outs = {}
    for threads in ("1", "2"):
        assert main(["--images", str(d), "--threads", threads]) == 1
        outs[threads] = capsys.readouterr().out.splitlines()
    assert outs["1"] == outs["2"] and len(outs["2"]) == 5
    assert [json.loads(x)["image"] for x in outs["2"]] == [f"frame-{i}" for i in range(5)]
    assert "error" in json.loads(outs["2"][2])


# ------------------------------------------------------------------ ARIS recordings and ROS bags


def _records(text: str) -> list[dict]:
    return [json.loads(x) for x in text.splitlines()]


def _check_range_bearing(rec: dict, geometry: FanGeometry) -> None:
    """range_bearing has one [range_m, bearing_deg] per proposal: its box centre through the geometry."""
    props, rb = np.array(rec["proposals"]), np.array(rec["range_bearing"])
    assert len(props) > 0 and rb.shape == (len(props), 2)
    cx, cy = props[:, 0] + props[:, 2] / 2, props[:, 1] + props[:, 3] / 2
    dx = (cx - geometry.apex_x) * geometry.metres_per_pixel
    dy = (geometry.apex_y - cy) * geometry.metres_per_pixel
    np.testing.assert_allclose(rb[:, 0], np.hypot(dx, dy), atol=2e-3)
    np.testing.assert_allclose(
        rb[:, 1], np.degrees(np.arctan2(dx, dy)), atol=1e-2
    )  # boxes rounded to 0.01 px


def _aris_geometry(path: Path) -> FanGeometry:
    with open_aris(path) as f:
        return aris_fan(f.read_frame(0)).geometry


def test_aris_recording_gives_one_line_per_frame_with_range_bearing(aris_sample, capsys):
    assert main(["--aris", str(aris_sample), "--top-k", "5", "--threads", "2"]) == 0
    cap = capsys.readouterr()
    recs = _records(cap.out)
    assert [r["image"] for r in recs] == [f"sample#{i}" for i in range(6)]
    geom = _aris_geometry(aris_sample)
    for r in recs:
        assert set(r) == {"image", "width", "height", "proposals", "range_bearing"}
        assert (r["width"], r["height"]) == (146, 480) and len(r["proposals"]) == 5
        _check_range_bearing(r, geom)
    assert "sonar-detect: 6 frames, 0 failed" in cap.err


def test_truncated_aris_gives_good_frames_then_an_error_line(aris_sample, tmp_path, capsys):
    cut = tmp_path / "cut.aris"
    cut.write_bytes(aris_sample.read_bytes()[: 1024 + 2 * (1024 + 96000) + 100])
    assert main(["--aris", str(cut), "--top-k", "2"]) == 1
    cap = capsys.readouterr()
    recs = _records(cap.out)
    assert [r["image"] for r in recs] == ["cut#0", "cut#1", "cut#2"]
    assert "proposals" in recs[1] and recs[2] == {
        "image": "cut#2",
        "error": f"{cut}: frame 2 is truncated: 100 of 1024 header bytes",
    }
    assert f"sonar-detect: {cut}: frame 2 is truncated" in cap.err


@pytest.mark.parametrize("storage", STORAGES)
def test_bags_of_each_storage(aris_sample, tmp_path, capsys, storage):
    sonar = tmp_path / ("sonar.bag" if storage == "ros1" else "sonar")
    write_bag(sonar, "/fls/raw", PROJECTED_SONAR_IMAGE, aris_sonar_messages(aris_sample), storage)
    assert main(["--bag", str(sonar), "--topic", "/fls/raw", "--top-k", "3"]) == 0
    recs = _records(capsys.readouterr().out)
    assert [r["image"] for r in recs] == [f"sonar#{i}" for i in range(6)]
    geom = _aris_geometry(aris_sample)
    for r in recs:
        _check_range_bearing(r, geom)
    base = [synth_frame(i).image for i in range(2)]
    native = {  # each encoding in its own dtype and full scale
        "mono8": base,
        "mono16": [im.astype(np.uint16) * 257 for im in base],
        "32FC1": [im.astype(np.float32) / 255 for im in base],
    }
    for encoding, images in native.items():
        path = tmp_path / (f"{encoding}.bag" if storage == "ros1" else encoding)
        msgs = [(i, encode_image(im, Header(10 + i, 0, "fls"), encoding)) for i, im in enumerate(images)]
        write_bag(path, "/fls/image", IMAGE, msgs, storage)
        assert main(["--bag", str(path), "--topic", "/fls/image", "--top-k", "4"]) == 0, encoding
        recs = _records(capsys.readouterr().out)
        assert [r["image"] for r in recs] == [f"{encoding}#0", f"{encoding}#1"]
        assert all(set(r) == {"image", "width", "height", "proposals"} for r in recs)  # no geometry
        assert all((r["width"], r["height"], len(r["proposals"])) == (320, 480, 4) for r in recs)


def test_bag_problems_give_one_line(tmp_path, capsys):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from sonar_proposals.runtime.ros2.messages import ros_header, serialize
    from sonar_proposals.runtime.ros2.msgtypes import STRING, typestore

    types = typestore().types
    rgb = types[IMAGE](
        header=ros_header(Header(1, 0, "cam")),
        height=1,
        width=1,
        encoding="bgr8",
        is_bigendian=0,
        step=3,
        data=np.zeros(3, np.uint8),
    )
    path = tmp_path / "cam"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/rgb", IMAGE, typestore=typestore())
        w.write(c, 1, serialize(rgb, IMAGE))
        c = w.add_connection("/chat", STRING, typestore=typestore())
        w.write(c, 2, serialize(types[STRING](data="hi"), STRING))
    assert main(["--bag", str(path), "--topic", "/none"]) == 2
    err = capsys.readouterr().err
    assert err == (
        f"sonar-detect: error: {path}: no topic '/none'; the bag has /chat (std_msgs/msg/String), "
        "/rgb (sensor_msgs/msg/Image)\n"
    )
    assert main(["--bag", str(path), "--topic", "/chat"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "topic /chat has type std_msgs/msg/String, not one of" in err
    assert main(["--bag", str(path), "--topic", "/rgb"]) == 1
    cap = capsys.readouterr()
    assert cap.err.splitlines()[0] == (
        f"sonar-detect: {path}: /rgb message 0: sensor_msgs/msg/Image: unsupported encoding 'bgr8' "
        "(supported: mono8, 8UC1, mono16, 16UC1, 32FC1)"
    )
    assert [r["image"] for r in _records(cap.out)] == ["cam#0"]
    for argv in (["--bag", str(path)], ["--aris", "x.aris", "--topic", "/t"], ["--aris", "x", "--list", "l"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2


def test_max_side_flag_reaches_the_engine(tmp_path):
    """--max-side 0 turns resampling off; a value sets the working size; default: the model's."""
    from sonar_proposals.runtime.detect import parse_args
    from sonar_proposals.runtime.engine import Engine

    engine = Engine("fast")
    base = engine.default_config()
    for flags, want in (([], base.max_side), (["--max-side", "0"], None), (["--max-side", "300"], 300)):
        cfg = parse_args(["--images", str(tmp_path), *flags])
        assert engine.default_config(max_side=cfg.max_side).max_side == want
    for flags, want in (([], 320), (["--min-side", "0"], None), (["--min-side", "400"], 400)):
        cfg = parse_args(["--images", str(tmp_path), *flags])
        assert engine.default_config(min_side=cfg.min_side).min_side == want


def test_precision_picks_the_file_and_the_summary_names_it(tmp_path, capsys):
    d = _folder(tmp_path, n=1)
    lines = {}
    for precision in ("fp32", "int8"):
        assert main(["--images", str(d), "--model", "tiny", "--top-k", "5", "--precision", precision]) == 0
        out, err = capsys.readouterr()
        assert ("tiny-grid21-v1-int8+" in err) == (precision == "int8"), err
        lines[precision] = json.loads(out)["proposals"]
    assert lines["fp32"] != lines["int8"]  # two different computations ran
    assert main(["--images", str(d), "--precision", "int8"]) == 2  # fast has no int8 variant
    assert "fast.int8.onnx: int8 variant not found" in capsys.readouterr().err


def test_coco_proposals_are_sonar_detects_values():
    from sonar_proposals.runtime.detect import coco_proposals, proposals_json

    boxes = np.array([[1.004, 2.0, 11.0, 22.5], [0.0, 0.0, 4.0, 4.0]], np.float32)
    scores = np.array([0.123456, 0.5], np.float32)
    props, rb = coco_proposals(boxes, scores)
    assert props == [[1.0, 2.0, 10.0, 20.5, 0.12346], [0.0, 0.0, 4.0, 4.0, 0.5]] and rb is None
    g = FanGeometry(2.0, 2.0, 0.5)  # apex at (2, 2), half a metre a pixel
    _, rb = coco_proposals(boxes[1:], scores[1:], g)
    assert rb == [[0.0, 0.0]]  # the second box's centre is the apex
    line = json.loads(proposals_json("f", 10, 20, boxes, scores, g))
    assert line["proposals"] == props and line["range_bearing"][1] == [0.0, 0.0]


def _loop_reference(boxes, scores, geometry=None):
    """sonar-detect's values one by one with Python's round()."""
    b = np.asarray(boxes, np.float32)
    props = [
        [round(float(x1), 2), round(float(y1), 2), round(float(w), 2), round(float(h), 2), round(float(s), 5)]
        for (x1, y1, x2, y2), s, w, h in zip(b, scores, b[:, 2] - b[:, 0], b[:, 3] - b[:, 1])
    ]
    if geometry is None:
        return props, None
    rng, bearing = geometry.boxes_range_bearing(b)
    return props, [[round(float(r), 3), round(float(d), 3)] for r, d in zip(rng, bearing)]


def test_coco_values_round_as_pythons_round_does():
    from sonar_proposals.runtime.detect import coco_proposals

    rng = np.random.default_rng(0)
    xy = rng.uniform(-5, 2000, (20000, 2)).astype(np.float32)
    wh = rng.uniform(0, 300, (20000, 2)).astype(np.float32)
    # ties and near-ties of the 2nd decimal: exact binary halves (x.125, x.375) and float32 neighbours of x.xx5
    ties = np.array([0.125, 0.375, 2.675, 1.005, 10.125, 1023.875, -0.125, 0.005], np.float32)
    xy[: len(ties), 0] = ties
    xy[len(ties) : 2 * len(ties), 0] = np.nextafter(ties, np.float32(np.inf))
    boxes = np.concatenate([xy, xy + wh], axis=1).astype(np.float32)
    scores = rng.uniform(0, 1, 20000).astype(np.float32)
    scores[:4] = np.array([0.000005, 0.123455, 0.5, 0.999995], np.float32)
    g = FanGeometry(1000.0, 0.0, 0.0123)
    assert coco_proposals(boxes, scores, g) == _loop_reference(boxes, scores, g)
    assert coco_proposals(boxes[:0], scores[:0]) == ([], None)


def test_a_stream_model_gives_the_same_lines_on_one_engine_or_two(
    aris_sample, stream_model, capsys, monkeypatch
):
    """A model normalising by its stream's last frames (tests/conftest.py stream_model): each frame's
    proposals depend on the frames before it; two engines with frames in flight take the frames'
    turns in order, so --threads 2 writes the lines of --threads 1, which are the engine's own, frame
    after frame in one stream, and differ from the frames proposed alone."""
    from sonar_proposals.runtime import loader

    # every load on the blocked kernels: a timed trial picks per load, and the others round differently
    monkeypatch.setattr(loader, "_trial_ms", lambda session, *args, **kwargs: 1.0)
    model = stream_model(3)
    lines = {}
    for threads in ("1", "2"):
        assert main(["--aris", str(aris_sample), "--model", str(model), "--threads", threads]) == 0
        lines[threads] = capsys.readouterr().out
    assert lines["1"] == lines["2"]
    e = Engine(model)
    cfg, stream = e.default_config(), e.stream()
    alone = 0
    for rec, frame in zip(_records(lines["1"]), ArisFrames(aris_sample)):
        p = e.propose(frame.image, cfg, frame.geometry, stream=stream)
        want = json.loads(proposals_json(frame.name, 146, 480, p.boxes, p.scores, frame.geometry))
        assert rec == want
        q = e.propose(frame.image, cfg, frame.geometry)
        alone += not np.array_equal(q.boxes, p.boxes)
    assert alone >= 3  # the stream's statistics are not each frame's own
