"""The ``fast`` architecture: patch form vs dense form vs exported graph; model and windows must agree."""

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from sonar_proposals.export.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402
from sonar_proposals.export.cli import main  # noqa: E402
from sonar_proposals.export.errors import CheckpointError  # noqa: E402
from sonar_proposals.export.networks import ModelConfig, build_model, cell_logits, count_parameters  # noqa: E402
from sonar_proposals.runtime.engine import Engine, ProposalConfig  # noqa: E402
from sonar_proposals.runtime.errors import ConfigError  # noqa: E402
from sonar_proposals.runtime.loader import read_metadata  # noqa: E402
from sonar_proposals.runtime.windows import WindowConfig, padded_levels  # noqa: E402

WIN = WindowConfig.grid(sizes=(24, 40), aspects=(0.5, 1.0, 2.0))
CFG = ModelConfig(arch="fast", num_outputs=WIN.num_shapes, channels=(6, 6, 8, 4), fc_hidden=8)


def _checkpoint(tmp_path, cfg=CFG, windows=WIN):
    torch.manual_seed(0)
    model = build_model(cfg)
    with torch.no_grad():
        for p in model.parameters():
            p.mul_(1.5)
    path = tmp_path / "fast.pt"
    save_checkpoint(
        path,
        model,
        cfg,
        windows,
        {"mean": 40.0, "std": 25.0},
        {"source": "test"},
        {"val_loss": 0.1},
        "test-fast",
    )
    return path


def test_config_and_parameter_count():
    m = build_model(CFG)
    k = WIN.num_shapes
    backbone = (9 * 6 + 6) + (6 * 6 + 6) + (9 * 6 * 8 + 8) + (8 * 4 + 4)
    assert count_parameters(m) == backbone + (4 * 576 * 8 + 8) + (8 * k + k)
    assert ModelConfig.from_dict(CFG.to_dict()) == CFG
    assert (CFG.stride, CFG.feature_size) == (4, 24)
    # checkpoints written before issue 11 carry box_deltas: False (read), never True (refused)
    assert ModelConfig.from_dict({**CFG.to_dict(), "box_deltas": False}) == CFG
    with pytest.raises(CheckpointError, match="box deltas are no longer supported"):
        ModelConfig.from_dict({**CFG.to_dict(), "box_deltas": True})
    with pytest.raises(ConfigError, match="unknown arch"):
        ModelConfig(arch="yolo")


def test_dense_form_equals_patch_form():
    torch.manual_seed(1)
    m = build_model(CFG).eval()
    level = torch.randn(1, 1, 120, 136)
    with torch.no_grad():
        logits = m.dense(level)  # (1, K, R, C)
        assert logits.shape[2:] == (120 // 4 - 23, 136 // 4 - 23)
        rows, cols = logits.shape[2:]
        r, c = torch.meshgrid(torch.arange(rows), torch.arange(cols), indexing="ij")
        ref = cell_logits(m, level, r.reshape(-1), c.reshape(-1))  # (R*C, K)
        np.testing.assert_allclose(logits[0].permute(1, 2, 0).reshape(-1, ref.shape[1]), ref, atol=1e-4)


def test_export_is_exact(tmp_path, capsys):
    args = [str(_checkpoint(tmp_path)), "-o", str(tmp_path / "f.onnx"), "--default-top-k", "30"]
    assert main(args + ["--default-nms", "0.6", "--default-pre-nms", "500"]) == 0
    out = capsys.readouterr().out
    assert "(a) conv head vs FC model" in out and "(b) onnxruntime vs torch" in out
    info = read_metadata(tmp_path / "f.onnx")
    assert info.output_names == ("objectness_0", "objectness_1", "objectness_2")
    assert "box_deltas" not in info.metadata
    engine = Engine(tmp_path / "f.onnx")
    cfg = engine.default_config()
    assert (cfg.top_k, cfg.nms_iou, cfg.pre_nms) == (30, 0.6, 500)
    model, _, windows, blob = load_checkpoint(tmp_path / "fast.pt")
    frame = np.random.default_rng(0).integers(0, 256, (240, 200)).astype(np.uint8)
    _, outs = engine._run(frame)
    lv = torch.from_numpy((padded_levels(frame.astype(np.float32), windows)[1] - 40.0) / 25.0)[None, None]
    with torch.no_grad():
        logits = model.dense(lv.float())
    np.testing.assert_allclose(outs[1], torch.sigmoid(logits).numpy(), atol=1e-5)
    props = engine.propose(frame)
    assert 0 < len(props) <= 30 and np.all(props.boxes[:, 2] <= 200) and np.all(props.boxes[:, 3] <= 240)
    boxes, scores = engine.scored_windows(frame)
    np.testing.assert_array_equal(boxes, windows.all_windows(240, 200))  # the windows themselves
    assert scores.shape == (boxes.shape[0],)
    tiny = engine.propose(np.zeros((50, 40), np.uint8), ProposalConfig(top_k=5))
    assert len(tiny) == 5 and np.all(tiny.boxes[:, 2] <= 40) and np.all(tiny.boxes[:, 3] <= 50)


def test_int8_variant(tmp_path):
    ckpt = _checkpoint(tmp_path)
    args = [str(ckpt), "-o", str(tmp_path / "q.onnx"), "--no-check", "--int8", "--calibration-frames", "2"]
    assert main(args) == 0
    info = read_metadata(tmp_path / "q.int8.onnx")
    assert info.model_id == "test-fast-int8"
    assert len(Engine(tmp_path / "q.int8.onnx").propose(np.full((240, 200), 30, np.uint8))) > 0


def test_window_stride_must_match_the_model(tmp_path):
    with pytest.raises(ConfigError, match=r"fast.pt: .*stride 8\).*input size 96, downsampling 4"):
        _checkpoint(tmp_path, windows=dataclasses.replace(WIN, stride=8))
    with pytest.raises(ConfigError, match=r"receptive 96.*input size 64"):
        _checkpoint(tmp_path, cfg=dataclasses.replace(CFG, input_size=64))
    # a checkpoint whose window configuration was changed afterwards is refused at load and export
    path = _checkpoint(tmp_path)
    blob = torch.load(path, weights_only=True)
    blob["window_config"] = dataclasses.replace(WIN, stride=8).to_json()
    torch.save(blob, path)
    with pytest.raises(CheckpointError, match="stride 8"):
        load_checkpoint(path)
    assert main([str(path), "-o", str(tmp_path / "x.onnx")]) == 2
