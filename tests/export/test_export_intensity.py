"""export-onnx --intensity / --default-fan-only: the keys travel in the model and the engine applies them."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from sonar_proposals.export.checkpoint import save_checkpoint  # noqa: E402
from sonar_proposals.export.cli import main  # noqa: E402
from sonar_proposals.export.networks import ModelConfig, build_model  # noqa: E402
from sonar_proposals.runtime.contract import INTENSITY_KEY  # noqa: E402
from sonar_proposals.runtime.engine import Engine  # noqa: E402
from sonar_proposals.runtime.normalize import Intensity  # noqa: E402
from sonar_proposals.runtime.windows import WindowConfig  # noqa: E402

WIN = WindowConfig.grid(sizes=(24, 40), aspects=(0.5, 1.0, 2.0))


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    cfg = ModelConfig(arch="tiny", num_outputs=WIN.num_shapes, channels=(8, 8, 8, 6))
    model = build_model(cfg)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_checkpoint(path, model, cfg, WIN, {"mean": 0.0, "std": 40.0}, {}, {}, "test-intensity")
    return path


def _frame():
    """A 240 x 200 frame: a fan-like triangle of values 10..60 (never saturating at x4), black outside."""
    rng = np.random.default_rng(0)
    ys, xs = np.mgrid[0:240, 0:200]
    fan = np.abs(xs - 100) < (240 - ys) * 0.4
    return np.where(fan, rng.integers(10, 61, (240, 200)), 0).astype(np.uint8)


def test_without_the_flags_the_model_has_no_intensity_key(tmp_path, checkpoint):
    assert main([str(checkpoint), "-o", str(tmp_path / "m.onnx"), "--no-check"]) == 0
    e = Engine(tmp_path / "m.onnx")
    assert INTENSITY_KEY not in e.info.metadata and e.info.intensity is None
    assert e.default_config().fan_only is False


def test_intensity_and_fan_only_travel_and_are_applied(tmp_path, checkpoint):
    out = tmp_path / "n.onnx"
    args = [
        str(checkpoint),
        "-o",
        str(out),
        "--no-check",
        "--intensity",
        '{"center": 70}',
        "--default-fan-only",
    ]
    assert main(args) == 0
    e = Engine(out, precision="fp32")
    assert e.info.intensity == Intensity(center=70.0)
    assert json.loads(e.info.metadata[INTENSITY_KEY])["name"] == "fan-median-range"
    assert e.default_config().fan_only is True and e.default_config(fan_only=False).fan_only is False
    frame = _frame()
    ref = e.propose(frame)
    for changed in (frame * 4, np.where(frame > 0, frame + 20, 0), np.where(frame > 0, frame // 4 + 1, 0)):
        got = e.propose(changed.astype(np.uint8))  # a gain x4, an offset of +20 levels (black stays black)
        if changed.max() > 100:  # exact: the percentiles are x4 / +20 exactly (x0.25 rounds to levels)
            np.testing.assert_allclose(got.scores, ref.scores, atol=1e-5)
            np.testing.assert_array_equal(got.boxes, ref.boxes)
        else:
            assert np.abs(got.scores - ref.scores).max() < 0.05
    assert main([str(checkpoint), "-o", str(tmp_path / "plain.onnx"), "--no-check"]) == 0
    plain = Engine(tmp_path / "plain.onnx")
    assert not np.allclose(plain.maps(frame * 4)[0], plain.maps(frame)[0])  # without the key: raw values


def test_bad_intensity_parameters_exit_2(tmp_path, checkpoint, capsys):
    for bad in ('{"low": 70}', "[1]", "{"):
        with pytest.raises(SystemExit) as exit_:
            main([str(checkpoint), "-o", str(tmp_path / "b.onnx"), "--no-check", "--intensity", bad])
        assert exit_.value.code == 2
        assert "--intensity: invalid parameters" in capsys.readouterr().err.strip().splitlines()[-1]
    assert not (tmp_path / "b.onnx").exists()


def test_int8_calibrates_on_the_normalised_frames_the_network_sees(tmp_path, checkpoint):
    """A normalised model's int8 variant is calibrated on its working frames (export/quantize.py
    network_inputs): the intensity mapping of each calibration frame, hand-checked against
    Intensity.apply over the frame's non-zero span; a model without the key gets the frames as they are."""
    from sonar_proposals.export.quantize import network_inputs
    from sonar_proposals.runtime.valid import span_mask

    out = tmp_path / "n.onnx"
    assert main([str(checkpoint), "-o", str(out), "--no-check", "--intensity", "{}"]) == 0
    frame = _frame()
    got = network_inputs(out, [frame.astype(np.float32) * 2])[0]  # 0..255 float values, as read from PNG
    want = Intensity().apply((frame * 2).astype(np.float32), span_mask(frame))
    np.testing.assert_array_equal(got, want)
    assert np.median(got[frame > 0]) == pytest.approx(Intensity().center, abs=1e-4)
    assert main([str(checkpoint), "-o", str(tmp_path / "plain.onnx"), "--no-check"]) == 0
    raw = network_inputs(tmp_path / "plain.onnx", [frame.astype(np.float32)])[0]
    np.testing.assert_array_equal(raw, frame.astype(np.float32))
    assert main([str(out), "--int8", "--calibration-frames", "2"]) == 0
    assert (tmp_path / "n.int8.onnx").is_file()


def test_a_stream_model_normalises_by_its_streams_last_frames(tmp_path, checkpoint):
    """``--intensity '{"frames": 3}'``: the engine's working frame is the frame mapped by the medians of
    the stream's last 3 frames' statistics, computed here by hand from Intensity.stats; a gain held over
    the stream gives the proposals of the stream as recorded; without a stream the frame's own."""
    out = tmp_path / "s.onnx"
    assert main([str(checkpoint), "-o", str(out), "--no-check", "--intensity", '{"frames": 3}']) == 0
    e = Engine(out, precision="fp32")
    assert e.info.intensity == Intensity(frames=3) and e.stream().frames == 3
    base = _frame()
    fan = base > 0
    scenes = [np.where(fan, np.clip(base.astype(int) + k * 5, 0, 255), 0).astype(np.uint8) for k in range(4)]
    own = [e.info.intensity.stats(s, fan) for s in scenes]
    s = e.stream()
    for k, scene in enumerate(scenes):
        window = own[max(0, k - 2) : k + 1]
        med = float(np.median([m for m, _ in window]))
        rng = float(np.median([r for _, r in window]))
        want = np.where(fan, 69.0 + 85.0 * (scene.astype(np.float32) - med) / rng, 0.0)
        np.testing.assert_allclose(e.working(scene, stream=s)[0], want, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(e.working(scenes[3])[0], e.info.intensity.apply(scenes[3], fan), atol=1e-6)
    recorded, doubled = e.stream(), e.stream()
    for scene in scenes:  # values 10..75: x2 never saturates, and the percentiles double exactly
        ref = e.propose(scene, stream=recorded)
        got = e.propose((scene * 2).astype(np.uint8), stream=doubled)
        np.testing.assert_allclose(got.scores, ref.scores, atol=1e-5)
        np.testing.assert_array_equal(got.boxes, ref.boxes)
