"""export/checkpoint.py against hostile files: torch_load and read_checkpoint give one line, never run code."""

import pickle
import re

import pytest

torch = pytest.importorskip("torch")

from sonar_proposals.export.checkpoint import read_checkpoint, save_checkpoint, torch_load  # noqa: E402
from sonar_proposals.export.cli import main  # noqa: E402
from sonar_proposals.export.errors import CheckpointError  # noqa: E402
from sonar_proposals.export.networks import ModelConfig, build_model  # noqa: E402
from sonar_proposals.runtime.windows import WindowConfig  # noqa: E402

WIN = WindowConfig.grid(sizes=(24,), aspects=(1.0,))
CFG = ModelConfig(arch="tiny", num_outputs=WIN.num_shapes, channels=(4, 4, 4, 4))
REFUSED = "not a readable checkpoint (unsafe or unknown pickle content refused)"


class Payload:
    """Unpickling this (with a plain unpickler) would create the marker file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture
def blob(tmp_path):
    path = tmp_path / "good.pt"
    save_checkpoint(
        path, build_model(CFG), CFG, WIN, {"mean": 40.0, "std": 25.0}, {"source": "test"}, {}, "t-1"
    )
    return torch_load(path)


def _export(tmp_path, capsys, path) -> str:
    """Run export-onnx on ``path``; it must exit 2 with exactly one stderr line, which is returned."""
    assert main([str(path), "-o", str(tmp_path / "x.onnx")]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1, err
    assert "weights_only" not in err
    return err.strip()


def test_good_checkpoint_reads(tmp_path, blob):
    torch.save(blob, tmp_path / "again.pt")
    assert read_checkpoint(tmp_path / "again.pt")["normalization"] == {"mean": 40.0, "std": 25.0}


def test_bare_pickle_is_refused_in_one_line(tmp_path, capsys):
    path = tmp_path / "bare.pt"
    path.write_bytes(pickle.dumps({"format": "sonar-proposals-checkpoint"}))
    with pytest.raises(CheckpointError) as info:
        torch_load(path)
    assert str(info.value) == f"{path}: {REFUSED}"
    assert _export(tmp_path, capsys, path) == f"export-onnx: {path}: {REFUSED}"


@pytest.mark.parametrize("how", ["pickle", "torch.save"])
def test_malicious_pickle_payload_never_runs(tmp_path, capsys, how):
    marker = tmp_path / "marker"
    path = tmp_path / "evil.pt"
    if how == "pickle":
        path.write_bytes(pickle.dumps(Payload(marker)))
    else:
        torch.save({"format": "sonar-proposals-checkpoint", "x": Payload(marker)}, path)
    assert not marker.exists()
    assert _export(tmp_path, capsys, path) == f"export-onnx: {path}: {REFUSED}"
    assert not marker.exists()
    if how == "pickle":  # the payload is real: an unrestricted load runs it
        pickle.loads(path.read_bytes())
    else:
        torch.load(path, weights_only=False)
    assert marker.exists()


def test_corrupt_pickle_data_names_the_error(tmp_path):
    path = tmp_path / "text.pt"
    path.write_bytes(b"hello world\n")  # 'h' is BINGET of memo 101, which is empty
    with pytest.raises(CheckpointError, match=r"text.pt: not a readable checkpoint \(KeyError: 101\)$"):
        torch_load(path)


@pytest.mark.parametrize(
    "norm, problem",
    [
        ({}, "has keys [], expected ['mean', 'std']"),
        ("x", "is a str, not a dict with mean and std"),
        ({"mean": 0, "std": 0}, "std 0 is not a finite number > 0"),
        ({"mean": 1.0, "std": -2.0}, "std -2.0 is not a finite number > 0"),
        ({"mean": float("nan"), "std": 1.0}, "mean nan is not a finite number"),
        ({"mean": 1.0, "std": float("inf")}, "std inf is not a finite number > 0"),
        ({"mean": True, "std": 1.0}, "mean True is not a finite number"),
        ({"mean": "1", "std": 1.0}, "mean '1' is not a finite number"),
        ({"mean": 10**400, "std": 1.0}, "mean 1000000000000000000000000000000000000... is not"),
        ({"mean": 1.0, "std": 1.0, "gain": 2}, "has keys ['gain', 'mean', 'std'], expected ['mean', 'std']"),
    ],
)
def test_bad_normalization(tmp_path, capsys, blob, norm, problem):
    path = tmp_path / "norm.pt"
    torch.save({**blob, "normalization": norm}, path)
    with pytest.raises(CheckpointError) as info:
        read_checkpoint(path)
    assert str(info.value).startswith(f"{path}: checkpoint field 'normalization' ")
    assert problem in str(info.value)
    assert _export(tmp_path, capsys, path) == f"export-onnx: {info.value}"


@pytest.mark.parametrize(
    "key, value, problem",
    [
        ("model_id", "", "checkpoint field 'model_id' is not a non-empty string"),
        ("model_id", 3, "checkpoint field 'model_id' is not a non-empty string"),
        ("model_config", [1], "checkpoint field 'model_config' is a list, not a dict"),
        ("window_config", {"stride": 4}, "checkpoint field 'window_config' is not a JSON object string"),
        ("window_config", "{not json", "checkpoint field 'window_config' is not a JSON object string"),
        ("window_config", "[1, 2]", "checkpoint field 'window_config' is not a JSON object string"),
        ("state_dict", {"w": 1.0}, "checkpoint field 'state_dict' is not a dict of named tensors"),
        ("state_dict", "weights", "checkpoint field 'state_dict' is not a dict of named tensors"),
        ("training", "yes", "checkpoint field 'training' is a str, not a dict"),
        ("metrics", [0.1], "checkpoint field 'metrics' is a list, not a dict"),
        ("version", True, "checkpoint version True (this build reads 1)"),
        ("version", 2, "checkpoint version 2 (this build reads 1)"),
    ],
)
def test_bad_fields(tmp_path, capsys, blob, key, value, problem):
    path = tmp_path / "field.pt"
    torch.save({**blob, key: value}, path)
    with pytest.raises(CheckpointError, match=re.escape(f"field.pt: {problem}") + "$"):
        read_checkpoint(path)
    assert _export(tmp_path, capsys, path).endswith(problem)


def test_missing_field(tmp_path, blob):
    path = tmp_path / "short.pt"
    torch.save({k: v for k, v in blob.items() if k != "normalization"}, path)
    with pytest.raises(CheckpointError, match="short.pt: checkpoint lacks 'normalization'$"):
        read_checkpoint(path)
