"""trainer/sonars.py: other sonars and settings as augmentation, the runtime's normalisation in
training, and what export-onnx makes of a checkpoint trained with them."""

import numpy as np
import pytest
from sonar_proposals.runtime.errors import ConfigError
from sonar_proposals.runtime.normalize import Intensity
from sonar_proposals.runtime.valid import span_mask
from sonar_proposals.trainer import sonars
from sonar_proposals.trainer.sonars import (
    Reference,
    apply,
    change,
    check_changes,
    check_sonars,
    draw,
    normalise,
)


def _fan(h=120, w=160, seed=0):
    """An upward fan of values 20..99 (never saturating at x2), black outside, and two boxes in it."""
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[0:h, 0:w]
    fan = np.abs(xs + 0.5 - w / 2) < (h + 40 - ys) * 0.45
    img = np.where(fan, rng.integers(20, 100, (h, w)), 0).astype(np.uint8)
    boxes = np.array([[60, 40, 80, 60], [70, 80, 90, 100]], np.float32)
    return img, boxes


def test_share_outside_0_to_1_is_refused():
    check_sonars(0.0), check_sonars(1.0)
    for bad in (-0.1, 1.5):
        with pytest.raises(ConfigError, match=f"--sonars {bad}: a share"):
            check_sonars(bad)


def test_normalise_by_hand():
    # valid pixels 1..100 in a 10 x 10 block: median 50.5, p10 = 1 + 0.1 * 99 = 10.9, p90 = 90.1
    img = np.zeros((12, 12), np.uint8)
    img[1:11, 1:11] = np.arange(1, 101).reshape(10, 10)
    out = normalise(img)
    gain = 85.0 / (90.1 - 10.9)
    assert out[1, 1] == pytest.approx(69.0 + (1 - 50.5) * gain, abs=1e-4)
    assert out[10, 10] == pytest.approx(69.0 + (100 - 50.5) * gain, abs=1e-4)
    assert out[0, 0] == 0.0 and out[11, 5] == 0.0  # outside the fan
    # an offset and a factor on the fan's values change nothing
    shifted = img.copy()
    shifted[1:11, 1:11] = 2 * img[1:11, 1:11] + 7
    np.testing.assert_allclose(normalise(shifted), out, atol=1e-4)


def test_share_0_leaves_the_frame_and_the_generator_alone():
    img, boxes = _fan()
    rng = np.random.default_rng(3)
    out, b = change(img, boxes, rng, 0.0)
    assert out is img and b is boxes
    assert rng.random() == np.random.default_rng(3).random()


def test_changes_are_drawn_from_the_generator_and_keep_boxes_inside():
    img, boxes = _fan()
    shapes, values = set(), 0
    for seed in range(40):
        a, ba = change(img, boxes, np.random.default_rng(seed), 1.0)
        b, bb = change(img, boxes, np.random.default_rng(seed), 1.0)
        np.testing.assert_array_equal(a, b), np.testing.assert_array_equal(ba, bb)
        assert a.dtype == np.uint8 and ba.dtype == np.float32 and ba.shape[1] == 4
        h, w = a.shape
        assert (ba[:, 0] >= 0).all() and (ba[:, 2] <= w + 1e-3).all() and (ba[:, 3] <= h + 1e-3).all()
        shapes.add(a.shape)
        values += a.shape == img.shape and not np.array_equal(a, img)
    assert len(shapes) > 3 and values > 5  # resolution and wider fans change the size; the rest the values


def test_intensity_changes_leave_the_black_outside_the_fan_black(monkeypatch):
    monkeypatch.setattr(sonars, "P_APERTURE", 0.0)
    monkeypatch.setattr(sonars, "P_RESOLUTION", 0.0)
    img, boxes = _fan()
    outside = ~span_mask(img)
    for seed in range(20):
        a, b = change(img, boxes, np.random.default_rng(seed), 1.0)
        assert a.shape == img.shape and not a[outside].any()
        np.testing.assert_array_equal(b, boxes)


torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from sonar_proposals.export.cli import main as export_main  # noqa: E402
from sonar_proposals.runtime.contract import INTENSITY_KEY  # noqa: E402
from sonar_proposals.runtime.engine import Engine  # noqa: E402
from sonar_proposals.trainer.rescore_train import main as rescore_main  # noqa: E402
from sonar_proposals.trainer.train import main as train_main  # noqa: E402


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny model trained 1 epoch on synthetic frames, all changed and normalised."""
    out = tmp_path_factory.mktemp("any")
    args = ["--synthetic", "4", "--epochs", "1", "--sonars", "1", "--intensity", "--out", str(out)]
    assert train_main(args) == 0
    return out / "best.pt"


def test_checkpoint_records_it_and_export_stores_the_normalisation(trained, tmp_path):
    blob = torch.load(trained, weights_only=False)
    assert blob["training"]["config"]["intensity"] is True and blob["training"]["config"]["sonars"] == 1.0
    assert blob["training"]["intensity"] == Intensity().to_json()  # version 3: the stream's, the tail
    assert export_main([str(trained), "-o", str(tmp_path / "m.onnx"), "--no-check"]) == 0
    e = Engine(tmp_path / "m.onnx")
    assert e.info.metadata[INTENSITY_KEY] == Intensity().to_json() and e.info.intensity == Intensity()
    # what the engine feeds the network is what training fed it
    img, _ = _fan()
    np.testing.assert_allclose(e.working(img)[0], normalise(img), atol=1e-5)


def test_bad_share_and_crops_input_exit_2(tmp_path, capsys):
    assert train_main(["--synthetic", "4", "--sonars", "1.5", "--out", str(tmp_path / "a")]) == 2
    assert "--sonars 1.5: a share" in capsys.readouterr().err
    args = ["--synthetic", "4", "--input", "crops", "--intensity", "--out", str(tmp_path / "b")]
    assert train_main(args) == 2
    assert "--sonars and --intensity go with --input frames" in capsys.readouterr().err


def test_a_rescorer_of_raw_crops_is_refused_beside_a_normalised_model(trained, tmp_path, capsys):
    """The rescorer learns from the crops its proposal model's frames give: raw ones for a model
    without the normalisation; export-onnx refuses to pair it with a model that has it."""
    rs = tmp_path / "rs"
    args = ["--model", "runtime/models/tiny.onnx", "--synthetic", "4", "--epochs", "1", "--per-frame", "10"]
    args += ["--sonars", "1", "--size", "8", "--channels", "4,4", "--hidden", "4", "--out", str(rs)]
    assert rescore_main(args) == 0
    blob = torch.load(rs / "best.pt", weights_only=False)
    assert blob["training"]["proposal_intensity"] is False
    capsys.readouterr()
    assert export_main([str(trained), "-o", str(tmp_path / "m.onnx"), "--rescorer", str(rs / "best.pt")]) == 1
    assert not (tmp_path / "m.onnx").exists()
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "rescorer trained on raw crops, but this model's frames are normalised" in err


def test_a_training_frames_stream_takes_its_changes_of_values():
    """The other frames of a changed frame's stream are training frames under the same changes of
    values (trainer/sonars.py Reference): x0.5 halves the stream's median and range (up to 8-bit
    rounding), an aperture leaves them alone, no change gives the frames' statistics as recorded."""
    frames = [_fan(seed=s) for s in range(20)]
    ref = Reference(frames, pool=8, seed=0)
    assert len(ref.images) == 8 and ref.images[0].shape == (60, 80)  # every second pixel each way
    recorded = ref.stream((), np.random.default_rng(1))
    assert len(recorded) == 8  # min(frames - 1 = 15, the pool's 8)
    med, rng_ = recorded.current()
    assert med == pytest.approx(np.median([m for m, _ in ref.recorded]))
    half = ref.stream((("scale", 0.5),), np.random.default_rng(1)).current()
    assert half == pytest.approx((med / 2, rng_ / 2), abs=0.6)
    turned = ref.stream((("aperture", 30.0),), np.random.default_rng(1)).current()
    assert turned == (med, rng_)
    # the same draws, the same stream; at version 1 a stream holds nothing
    again = ref.stream((("scale", 0.5),), np.random.default_rng(1)).current()
    assert again == half
    assert len(Reference(frames, Intensity(version=1, frames=1)).stream((), np.random.default_rng(1))) == 0


def test_sonar_changes_keep_the_named_changes_of_the_same_draws():
    kept = 0
    for seed in range(30):
        every = draw(np.random.default_rng(seed), 1.0)
        some = draw(np.random.default_rng(seed), 1.0, ("gamma", "speckle"))
        assert some == tuple(op for op in every if op[0] in ("gamma", "speckle"))
        kept += len(some)
    assert kept > 10
    check_changes(("scale",))
    for bad in (("scale", "blur"), ()):
        with pytest.raises(ConfigError, match="--sonar-changes .*: names among aperture,resolution"):
            check_changes(bad)


def test_draw_then_apply_is_change():
    img, boxes = _fan()
    for seed in range(10):
        a, ba = change(img, boxes, np.random.default_rng(seed), 1.0)
        ops = draw(np.random.default_rng(seed), 1.0)
        b, bb = apply(img, boxes, ops)
        np.testing.assert_array_equal(a, b), np.testing.assert_array_equal(ba, bb)
    assert draw(np.random.default_rng(0), 0.0) == ()


@pytest.mark.parametrize(
    "flags,want",
    [
        (["--intensity-frames", "1", "--intensity-tail", "0"], Intensity(version=1, frames=1)),
        (["--intensity-tail", "0"], Intensity(version=2)),
        (["--intensity-frames", "4", "--intensity-tail", "12.5"], Intensity(frames=4, tail=12.5)),
    ],
)
def test_intensity_flags_train_and_export_each_version(tmp_path, flags, want):
    """``--intensity-tail 0``: version 2 (no tail, as fast-any-v2 was trained), with
    ``--intensity-frames 1`` version 1 (a frame's own statistics, as tiny-any-v1 was); otherwise
    version 3 with the tail given; recorded in the checkpoint and written by export-onnx. A stream of
    0 frames or a negative tail is refused."""
    out = tmp_path / "m"
    args = ["--synthetic", "4", "--epochs", "1", "--intensity", *flags, "--out", str(out)]
    assert train_main(args) == 0
    blob = torch.load(out / "best.pt", weights_only=False)
    assert blob["training"]["intensity"] == want.to_json()
    assert export_main([str(out / "best.pt"), "-o", str(tmp_path / "m.onnx"), "--no-check"]) == 0
    assert Engine(tmp_path / "m.onnx").info.intensity == want
    for bad in (["--intensity-frames", "0"], ["--intensity-tail", "-1"]):
        assert train_main(["--synthetic", "4", "--intensity", *bad, "--out", str(tmp_path / "b")]) == 2
