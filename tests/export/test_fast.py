"""The ``fast`` architecture: patch form vs dense form vs exported graph, box deltas in the metadata."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from sonar_proposals.export.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402
from sonar_proposals.export.cli import main  # noqa: E402
from sonar_proposals.export.model import ModelConfig, build_model, cell_logits, count_parameters  # noqa: E402
from sonar_proposals.runtime.engine import Engine, ProposalConfig  # noqa: E402
from sonar_proposals.runtime.model import BUNDLED_MODEL, read_metadata  # noqa: E402
from sonar_proposals.runtime.windows import WindowConfig, padded_levels  # noqa: E402

WIN = WindowConfig.grid(sizes=(24, 40), aspects=(0.5, 1.0, 2.0))
CFG = ModelConfig(
    arch="fast", num_outputs=WIN.num_shapes, channels=(6, 6, 8, 4), fc_hidden=8, box_deltas=True
)


def _checkpoint(tmp_path, cfg=CFG):
    torch.manual_seed(0)
    model = build_model(cfg)
    with torch.no_grad():
        for p in model.parameters():
            p.mul_(1.5)
    path = tmp_path / "fast.pt"
    save_checkpoint(path, model, cfg, WIN, {"mean": 40.0, "std": 25.0}, {"source": "test"}, {"val_loss": 0.1},
                    "test-fast")  # fmt: skip
    return path


def test_config_and_parameter_count():
    m = build_model(CFG)
    k = WIN.num_shapes
    backbone = (9 * 6 + 6) + (6 * 6 + 6) + (9 * 6 * 8 + 8) + (8 * 4 + 4)
    assert count_parameters(m) == backbone + (4 * 576 * 8 + 8) + (8 * k + k) + (8 * 4 * k + 4 * k)
    assert ModelConfig.from_dict(CFG.to_dict()) == CFG
    assert "box_deltas" not in ModelConfig(arch="tiny").to_dict()  # the paper's configs are unchanged
    with pytest.raises(ValueError, match="box_deltas needs arch 'fast'"):
        ModelConfig(arch="tiny", box_deltas=True)


def test_dense_form_equals_patch_form():
    torch.manual_seed(1)
    m = build_model(CFG).eval()
    level = torch.randn(1, 1, 120, 136)
    with torch.no_grad():
        logits, deltas = m.dense(level)  # (1, K, R, C), (1, 4K, R, C)
        rows, cols = logits.shape[2:]
        r, c = torch.meshgrid(torch.arange(rows), torch.arange(cols), indexing="ij")
        ref = cell_logits(m, level, r.reshape(-1), c.reshape(-1))  # (R*C, K)
        np.testing.assert_allclose(logits[0].permute(1, 2, 0).reshape(-1, ref.shape[1]), ref, atol=1e-4)
        z = m.features(level)[:, :, 2:26, 3:27]  # the 24x24 feature window of cell (2, 3)
        np.testing.assert_allclose(m.head_deltas(z.flatten(1))[0], deltas[0, :, 2, 3], atol=1e-4)


def test_export_is_exact_and_carries_deltas(tmp_path, capsys):
    assert main([str(_checkpoint(tmp_path)), "-o", str(tmp_path / "f.onnx"), "--default-top-k", "30",
                 "--default-nms", "0.6", "--default-pre-nms", "500"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "(a) conv head vs FC model" in out and "(b) onnxruntime vs torch" in out
    info = read_metadata(tmp_path / "f.onnx")
    assert info.delta_names == ("deltas_0", "deltas_1", "deltas_2")
    assert json.loads(info.metadata["box_deltas"])["encoding"] == "center-log"
    engine = Engine(tmp_path / "f.onnx")
    cfg = engine.default_config()
    assert (cfg.top_k, cfg.nms_iou, cfg.pre_nms) == (30, 0.6, 500)
    model, _, windows, blob = load_checkpoint(tmp_path / "fast.pt")
    frame = np.random.default_rng(0).integers(0, 256, (240, 200)).astype(np.uint8)
    _, outs = engine._run(frame)
    lv = torch.from_numpy((padded_levels(frame.astype(np.float32), windows)[1] - 40.0) / 25.0)[None, None]
    with torch.no_grad():
        logits, deltas = model.dense(lv.float())
    np.testing.assert_allclose(outs[1], torch.sigmoid(logits).numpy(), atol=1e-5)
    np.testing.assert_allclose(outs[4], deltas.numpy(), atol=1e-4)
    props = engine.propose(frame)
    assert 0 < len(props) <= 30 and np.all(props.boxes[:, 2] <= 200) and np.all(props.boxes[:, 3] <= 240)
    assert np.all(props.boxes[:, 2] - props.boxes[:, 0] >= 1)
    boxes, scores = engine.scored_windows(frame)
    assert boxes.shape == (windows.all_windows(240, 200).shape[0], 4)
    assert not np.allclose(boxes, windows.all_windows(240, 200))  # refined, not the bare windows
    tiny = engine.propose(np.zeros((50, 40), np.uint8), ProposalConfig(top_k=5))
    assert len(tiny) == 5 and np.all(tiny.boxes[:, 2] <= 40) and np.all(tiny.boxes[:, 3] <= 50)


def test_int8_variant_keeps_the_delta_outputs(tmp_path):
    ckpt = _checkpoint(tmp_path)
    assert (
        main([str(ckpt), "-o", str(tmp_path / "q.onnx"), "--no-check", "--int8", "--calibration-frames", "2"])
        == 0
    )
    info = read_metadata(tmp_path / "q.int8.onnx")
    assert info.delta_names and info.model_id == "test-fast-int8"
    assert len(Engine(tmp_path / "q.int8.onnx").propose(np.full((240, 200), 30, np.uint8))) > 0


def test_models_without_deltas_still_load():
    info = read_metadata(BUNDLED_MODEL)
    assert info.delta_names == () and "box_deltas" not in info.metadata


def test_fast_without_deltas(tmp_path):
    cfg = ModelConfig(arch="fast", num_outputs=WIN.num_shapes, channels=(6, 6, 8, 4), fc_hidden=8)
    assert main([str(_checkpoint(tmp_path, cfg)), "-o", str(tmp_path / "n.onnx"), "--no-check"]) == 0
    assert read_metadata(tmp_path / "n.onnx").delta_names == ()
