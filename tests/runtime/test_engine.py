import numpy as np
import pytest
from sonar_proposals.protocol import FanGeometry
from sonar_proposals.runtime.boxes import box_iou
from sonar_proposals.runtime.engine import Engine, ProposalConfig, check_image, select
from sonar_proposals.runtime.errors import ConfigError, ImageError, ModelError
from sonar_proposals.runtime.synth import synth_frame


@pytest.fixture(scope="module")
def engine():
    return Engine()  # the bundled model


def test_ranked_proposals_on_a_frame(engine):
    f = synth_frame(1)
    p = engine.propose(f.image, ProposalConfig(top_k=50, nms_iou=0.5))
    assert len(p) == 50 and p.boxes.dtype == np.float32 and p.boxes.shape == (50, 4)
    assert np.all(np.diff(p.scores) <= 0) and np.all((p.scores >= 0) & (p.scores <= 1))
    assert np.all(p.boxes[:, :2] >= 0) and np.all(p.boxes[:, 2] <= 320) and np.all(p.boxes[:, 3] <= 480)
    iou = box_iou(p.boxes, p.boxes)
    assert np.all(iou[np.triu_indices(50, 1)] <= 0.5 + 1e-6)  # NMS applied


def test_ranking_is_the_best_windows_after_nms(engine):
    f = synth_frame(2).image
    boxes, scores = engine.scored_windows(f)
    assert boxes.shape[0] == scores.shape[0] == engine.model.windows.all_windows(480, 320).shape[0]
    p = engine.propose(f, ProposalConfig(top_k=5, nms_iou=0.8))
    assert p.scores[0] == scores.max()


def test_threshold_mode(engine):
    f = synth_frame(3).image
    _, scores = engine.scored_windows(f)
    t = float(np.quantile(scores, 0.999))
    p = engine.propose(f, ProposalConfig(top_k=None, threshold=t, nms_iou=1.0))
    assert len(p) == int((scores >= t).sum()) and p.scores.min() >= t


def test_tiny_empty_and_constant_frames(engine):
    for shape in [(1, 1), (10, 7), (95, 96), (100, 300)]:
        p = engine.propose(np.zeros(shape, np.uint8))
        assert len(p) > 0
        assert np.all(p.boxes[:, 2] <= shape[1]) and np.all(p.boxes[:, 3] <= shape[0])
        assert np.all(p.boxes[:, 2] > p.boxes[:, 0]) and np.all(p.boxes[:, 3] > p.boxes[:, 1])
    c = engine.propose(np.full((480, 320), 77, np.uint8), ProposalConfig(top_k=20))
    assert len(c) == 20 and np.isfinite(c.scores).all()
    assert engine.propose(np.zeros((480, 320), np.float32)).boxes.shape[1] == 4


def test_objectness_map_display(engine):
    m = engine.objectness_map(synth_frame(4).image)
    assert m.shape == (480, 320) and m.dtype == np.float32 and 0 <= m.min() <= m.max() <= 1


@pytest.mark.parametrize(
    "image, match",
    [
        ([[1, 2], [3, 4]], "must be a numpy array"),
        (np.zeros((4, 4, 3), np.uint8), r"must be 2-D \(H, W\)"),
        (np.zeros((0, 5), np.uint8), "outside 1..8192"),
        (np.zeros((9000, 5), np.uint8), "outside 1..8192"),
        (np.zeros((4, 4), np.int32), "dtype int32 not supported"),
        (np.array([[0, np.nan]], np.float32), "NaN or infinite"),
    ],
)
def test_bad_frames(image, match):
    with pytest.raises(ImageError, match=match):
        check_image(image)


def test_bad_configs():
    with pytest.raises(ConfigError, match="top_k must be >= 1"):
        ProposalConfig(top_k=0)
    with pytest.raises(ConfigError, match=r"threshold must be in \[0, 1\]"):
        ProposalConfig(threshold=2.0)
    with pytest.raises(ConfigError, match=r"nms_iou must be in \[0, 1\]"):
        ProposalConfig(nms_iou=-0.1)


def test_select_empty():
    p = select(np.zeros((0, 4), np.float32), np.zeros(0, np.float32), ProposalConfig())
    assert len(p) == 0 and p.boxes.shape == (0, 4)


def test_model_errors(tmp_path):
    with pytest.raises(ModelError, match="model file not found"):
        Engine(tmp_path / "none.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"\x08\x01garbage" * 50)
    with pytest.raises(ModelError, match="cannot load model"):
        Engine(tmp_path / "junk.onnx")


def test_foreign_onnx_model(tmp_path):
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    x, y = (helper.make_tensor_value_info(name, TensorProto.FLOAT, [1, 1, 4, 4]) for name in "xy")
    g = helper.make_graph([helper.make_node("Relu", ["x"], ["y"])], "g", [x], [y])
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)]), tmp_path / "relu.onnx")
    with pytest.raises(ModelError, match="not a sonar-proposals model"):
        Engine(tmp_path / "relu.onnx")


def test_observe_gives_a_stream_what_propose_gives_it(stream_model, aris_sample, monkeypatch):
    """``Engine.observe`` (sonar-batch's frames before a chunk) leaves a stream as ``propose`` with the
    same arguments does, frame after frame: a fan in a wider canvas (cropped), a frame over max_side with
    an odd height flipped for range down (block averaging after the flip), the ARIS sample's frames with
    their geometry (the polar hull, upsampled to min_side) fan only, and a frame without a valid pixel
    (which adds nothing); then the next frame's proposals are the same."""
    from sonar_proposals.runtime import loader
    from sonar_proposals.runtime.sources.frames import ArisFrames

    monkeypatch.setattr(loader, "_trial_ms", lambda session, *args, **kwargs: 1.0)
    engine = Engine(stream_model(4), precision="fp32")
    rng = np.random.default_rng(5)
    big = rng.integers(1, 200, (1001, 700)).astype(np.uint8)  # 1001 rows: an odd row left at factor 2
    big[:200] = 0
    wide = np.pad(synth_frame(3).image, ((0, 0), (400, 400)))
    aris = list(ArisFrames(aris_sample))[:3]
    fan_only, down = (
        engine.default_config(fan_only=True, min_side=320),
        engine.default_config(range_down=True),
    )
    cases = [(wide, None, None), (big, down, None), (np.zeros((480, 320), np.uint8), None, None)]
    cases += [(f.image, fan_only, f.geometry) for f in aris[:2]] + [(synth_frame(4).image, None, None)]
    g = aris[2].geometry  # at half resolution (73 x 240): upsampled to min_side
    small = np.ascontiguousarray(aris[2].image[::2, ::2])
    cases.insert(-1, (small, fan_only, FanGeometry(g.apex_x / 2, g.apex_y / 2, g.metres_per_pixel * 2)))
    assert engine.factor(*big.shape, down) == 2 and engine.factor(*small.shape, fan_only) == 1 / 2
    proposed, observed = engine.stream(), engine.stream()
    lengths = []
    for image, cfg, geometry in cases:
        engine.propose(image, cfg, geometry, stream=proposed)
        engine.observe(image, cfg, geometry, stream=observed)
        assert observed.current() == proposed.current()
        lengths.append(len(observed))
    assert lengths == [1, 2, 2, 3, 4, 4, 4]  # the empty frame added nothing; the window holds 4
    last = synth_frame(6).image
    a, b = engine.propose(last, stream=proposed), engine.propose(last, stream=observed)
    np.testing.assert_array_equal(a.boxes, b.boxes)
    np.testing.assert_array_equal(a.scores, b.scores)
    plain = Engine(precision="fp32")  # no normalisation: nothing to observe, the stream stays empty
    s = plain.stream()
    plain.observe(last, stream=s)
    assert len(s) == 0
