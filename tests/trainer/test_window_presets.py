"""resolve_windows: presets, JSON files, the bundled checkpoint (.pt) and model (.onnx)."""

from pathlib import Path

import pytest
from sonar_proposals.export.errors import CheckpointError
from sonar_proposals.runtime.errors import ConfigError, ModelError
from sonar_proposals.runtime.windows import WindowConfig
from sonar_proposals.trainer.window_presets import PRESETS, resolve_windows

ROOT = Path(__file__).resolve().parents[2]
FAST_PT = ROOT / "trainer" / "models" / "fast.pt"
FAST_ONNX = ROOT / "runtime" / "models" / "fast.onnx"


def test_checkpoint_and_model_give_the_same_windows():
    from_pt = resolve_windows(str(FAST_PT))
    from_onnx = resolve_windows(str(FAST_ONNX))
    assert isinstance(from_pt, WindowConfig) and from_pt == from_onnx
    assert from_pt == resolve_windows("grid21")  # the bundled model was trained on the grid21 preset
    assert from_pt.num_shapes == 21 and from_pt.scales == (1.0, 0.5, 0.25) and from_pt.padding == 24


def test_presets_and_json(tmp_path):
    assert resolve_windows(None) == resolve_windows("grid21")
    paper = resolve_windows("paper")
    assert paper.shapes == ((96.0, 96.0),) and paper.scales == (1.0,) and paper.padding == 0
    assert set(PRESETS) == {"paper", "grid21"}
    w = WindowConfig.grid(sizes=(24,), aspects=(1.0, 2.0), padding=48)
    path = tmp_path / "w.json"
    path.write_text(w.to_json())
    got = resolve_windows(str(path))
    assert got == w and got.shapes == ((24.0, 24.0), (33.941, 16.971))


def test_bad_specs_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match="unknown window configuration 'grid99'"):
        resolve_windows("grid99")
    bad = tmp_path / "bad.json"
    bad.write_text('{"receptive": 96}')
    with pytest.raises(ConfigError, match="bad.json"):
        resolve_windows(str(bad))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt"):
        resolve_windows(str(junk))
    model = tmp_path / "junk.onnx"
    model.write_bytes(b"not a model")
    with pytest.raises(ModelError, match="junk.onnx"):
        resolve_windows(str(model))
