"""sonar-average (trainer/average.py): the mean of checkpoints' weights, by hand; checkpoints of another
model or normalisation refused in one line."""

import pytest

torch = pytest.importorskip("torch")

from sonar_proposals.export.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint  # noqa: E402
from sonar_proposals.export.networks import ModelConfig, build_model  # noqa: E402
from sonar_proposals.runtime.windows import WindowConfig  # noqa: E402
from sonar_proposals.trainer.average import main  # noqa: E402

WIN = WindowConfig.grid(sizes=(24,), aspects=(1.0,))
CFG = ModelConfig(arch="tiny", num_outputs=WIN.num_shapes, channels=(4, 4, 4, 4))


def _checkpoint(path, fill: float, cfg=CFG, intensity=True, model_id="t-1"):
    model = build_model(cfg)
    with torch.no_grad():
        for p in model.parameters():
            p.fill_(fill)
    training = {"source": "test", "config": {"intensity": intensity}}
    save_checkpoint(
        path, model, cfg, WIN, {"mean": 40.0, "std": 25.0}, training, {"val_loss": fill}, model_id
    )
    return str(path)


def test_the_mean_of_three_by_hand(tmp_path, capsys):
    paths = [_checkpoint(tmp_path / f"e{i}.pt", v) for i, v in enumerate((1.0, 2.0, 6.0))]
    out = tmp_path / "avg.pt"
    assert main([*paths, "-o", str(out), "--model-id", "t-avg"]) == 0
    assert "the mean of 3 checkpoints" in capsys.readouterr().out
    model, cfg, win, blob = load_checkpoint(out)  # a checkpoint export-onnx reads
    assert cfg == CFG and blob["model_id"] == "t-avg" and blob["training"]["averaged"] == paths
    assert blob["metrics"] == {} and "train_state" not in blob
    for t in model.state_dict().values():
        assert torch.equal(t, torch.full_like(t, 3.0))  # (1 + 2 + 6) / 3


def test_another_model_or_normalisation_is_refused(tmp_path, capsys):
    a = _checkpoint(tmp_path / "a.pt", 1.0)
    wider = ModelConfig(arch="tiny", num_outputs=WIN.num_shapes, channels=(4, 4, 4, 8))
    b = _checkpoint(tmp_path / "b.pt", 1.0, cfg=wider)
    c = _checkpoint(tmp_path / "c.pt", 1.0, intensity=False)
    out = tmp_path / "avg.pt"
    assert main([a, b, "-o", str(out)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"sonar-average: error: {b}: its model_config differs from {a}'s: not the same model"
    )
    assert main([a, c, "-o", str(out)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"sonar-average: error: {c}: trained on frames normalised otherwise than {a}"
    )
    assert main([a, str(tmp_path / "none.pt"), "-o", str(out)]) == 2
    assert "none.pt" in capsys.readouterr().err and not out.exists()
    read_checkpoint(a)  # the inputs are untouched
