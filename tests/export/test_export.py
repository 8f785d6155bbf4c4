import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from sonar_proposals.export.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402
from sonar_proposals.export.cli import TOLERANCE, main  # noqa: E402
from sonar_proposals.export.networks import ModelConfig, build_model  # noqa: E402
from sonar_proposals.export.onnx_export import build_net, check_export, export_onnx, metadata  # noqa: E402
from sonar_proposals.runtime.contract import DEFAULT_MAX_SIDE  # noqa: E402
from sonar_proposals.runtime.engine import Engine  # noqa: E402
from sonar_proposals.runtime.loader import BUNDLED_MODEL, read_metadata  # noqa: E402
from sonar_proposals.runtime.windows import WindowConfig  # noqa: E402

CHECKPOINTS = Path(__file__).resolve().parents[2] / "trainer" / "models"  # in the repo, not the wheel
WIN = WindowConfig.grid(sizes=(24, 40), aspects=(0.5, 1.0, 2.0))
CONFIGS = {
    "tiny": ModelConfig(arch="tiny", num_outputs=WIN.num_shapes, channels=(8, 8, 8, 6)),
    "lenet": ModelConfig(arch="lenet", num_outputs=WIN.num_shapes, channels=(8, 8), fc_hidden=16),
}


def _checkpoint(tmp_path, arch):
    torch.manual_seed(0)
    model = build_model(CONFIGS[arch])
    with torch.no_grad():  # larger weights than the default init, so differences would show
        for p in model.parameters():
            p.mul_(3.0 if arch == "tiny" else 1.5)
    path = tmp_path / f"{arch}.pt"
    norm, training, metrics = {"mean": 40.0, "std": 25.0}, {"source": "test"}, {"val_loss": 0.1}
    save_checkpoint(path, model, CONFIGS[arch], WIN, norm, training, metrics, f"test-{arch}")
    return path


@pytest.mark.parametrize("arch", ["tiny", "lenet"])
def test_rewrite_is_exact(tmp_path, arch):
    model, _, windows, blob = load_checkpoint(_checkpoint(tmp_path, arch))
    net = build_net(model, windows, blob["normalization"])
    onnx_path = export_onnx(net, windows, metadata(blob, windows), tmp_path / "m.onnx")
    checks = check_export(model, net, windows, blob["normalization"], onnx_path)
    assert checks.head_vs_fc <= TOLERANCE
    assert checks.ort_vs_torch <= TOLERANCE  # with one torch thread too (test below)
    assert checks.cells_compared > 100 and 0 <= checks.cells_mean <= checks.cells_max < 1
    assert not list(tmp_path.glob("*.data"))  # self-contained


def test_rewrite_is_exact_with_one_torch_thread(tmp_path):
    """Another summation order (torch on one thread, as the trainers set it) stays within TOLERANCE:
    1e-5 failed here (1.007e-5)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model, _, windows, blob = load_checkpoint(_checkpoint(tmp_path, "tiny"))
        net = build_net(model, windows, blob["normalization"])
        onnx_path = export_onnx(net, windows, metadata(blob, windows), tmp_path / "m.onnx")
        checks = check_export(model, net, windows, blob["normalization"], onnx_path)
    finally:
        torch.set_num_threads(threads)
    assert checks.head_vs_fc <= TOLERANCE and checks.ort_vs_torch <= TOLERANCE


def test_metadata_carries_what_the_runtime_needs(tmp_path):
    ckpt = _checkpoint(tmp_path, "tiny")
    assert main([str(ckpt), "-o", str(tmp_path / "t.onnx"), "--no-check"]) == 0
    info = read_metadata(tmp_path / "t.onnx")
    assert info.model_id == "test-tiny" and info.windows == WIN
    assert json.loads(info.metadata["normalization"])["mean"] == 40.0
    assert info.training == {"source": "test"}
    props = Engine(tmp_path / "t.onnx").propose(np.full((240, 200), 30, np.uint8))
    assert len(props) > 0


def test_cli_prints_the_three_checks(tmp_path, capsys):
    assert main([str(_checkpoint(tmp_path, "tiny")), "-o", str(tmp_path / "c.onnx")]) == 0
    out = capsys.readouterr().out
    assert "(a) conv head vs FC model" in out and "(b) onnxruntime vs torch" in out and "(c)" in out


def test_int8_variant(tmp_path, capsys):
    ckpt = _checkpoint(tmp_path, "tiny")
    assert (
        main([str(ckpt), "-o", str(tmp_path / "q.onnx"), "--no-check", "--int8", "--calibration-frames", "3"])
        == 0
    )
    assert (tmp_path / "q.int8.onnx").is_file()
    assert "int8 vs fp32" in capsys.readouterr().out
    assert read_metadata(tmp_path / "q.int8.onnx").model_id == "test-tiny-int8"


def test_int8_variant_of_an_exported_model(tmp_path, capsys):
    ckpt = _checkpoint(tmp_path, "tiny")
    assert main([str(ckpt), "-o", str(tmp_path / "e.onnx"), "--no-check"]) == 0
    before = (tmp_path / "e.onnx").read_bytes()
    assert main([str(tmp_path / "e.onnx"), "--int8", "--calibration-frames", "2"]) == 0
    assert "wrote " + str(tmp_path / "e.int8.onnx") in capsys.readouterr().out
    assert (tmp_path / "e.onnx").read_bytes() == before  # the model itself is left as it was
    assert read_metadata(tmp_path / "e.int8.onnx").model_id == "test-tiny-int8"
    for args, match in [
        ([], "e.onnx: an exported model: give --int8, or --rescorer with -o"),
        (
            ["--int8", "-o", str(tmp_path / "x.onnx")],
            "e.onnx: -o need --rescorer for an exported model",
        ),
        (["--int8", "--default-top-k", "5"], "e.onnx: --default-top-k need --rescorer"),
    ]:
        assert main([str(tmp_path / "e.onnx"), *args]) == 1
        err = capsys.readouterr().err
        assert match in err and err.count("\n") == 1
    assert main([str(tmp_path / "e.int8.onnx"), "--int8"]) == 1
    assert "e.int8.onnx: an int8 variant; give its fp32 model" in capsys.readouterr().err
    (tmp_path / "n.onnx").write_bytes(b"not onnx")
    assert main([str(tmp_path / "n.onnx"), "--int8"]) == 1
    assert "n.onnx" in capsys.readouterr().err and not (tmp_path / "n.int8.onnx").exists()
    # exported again without --int8: the old int8 variant (the engine would load it) goes
    assert main([str(ckpt), "-o", str(tmp_path / "e.onnx"), "--no-check"]) == 0
    assert "removed " + str(tmp_path / "e.int8.onnx") in capsys.readouterr().out
    assert not (tmp_path / "e.int8.onnx").exists()


def test_a_quantisation_that_fails_half_way_leaves_no_file(tmp_path, monkeypatch):
    from sonar_proposals.export import quantize as q

    ckpt = _checkpoint(tmp_path, "tiny")
    assert main([str(ckpt), "-o", str(tmp_path / "m.onnx"), "--no-check"]) == 0

    def crash(src, dst):  # the quantised graph is written; the process dies before its metadata
        raise OSError("disk full")

    monkeypatch.setattr(q, "_copy_metadata", crash)
    with pytest.raises(OSError, match="disk full"):
        q.quantize(tmp_path / "m.onnx", tmp_path / "m.int8.onnx", [np.zeros((240, 200), np.float32)])
    assert sorted(p.name for p in tmp_path.iterdir() if "int8" in p.name) == []  # nothing for auto to find


@pytest.mark.parametrize(
    "content, match",
    [
        (None, "no such checkpoint file"),
        (b"", "not a readable checkpoint"),
        (b"\x00garbage" * 10, "not a readable checkpoint"),
        ("truncated", "not a readable checkpoint"),
        ("foreign", "not a sonar-proposals checkpoint"),
    ],
)
def test_bad_checkpoints_exit_2_with_one_line(tmp_path, capsys, content, match):
    path = tmp_path / "bad.pt"
    if content == "truncated":
        good = _checkpoint(tmp_path, "tiny").read_bytes()
        path.write_bytes(good[: len(good) // 2])
    elif content == "foreign":
        torch.save({"state_dict": {}, "hello": 1}, path)
    elif content is not None:
        path.write_bytes(content)
    assert main([str(path), "-o", str(tmp_path / "x.onnx")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and match in err


ANY_SONAR = Path(__file__).resolve().parents[2] / "models" / "any-sonar"  # candidates (their README)


@pytest.mark.parametrize(
    "folder, name",
    [(CHECKPOINTS, "tiny"), (CHECKPOINTS, "fast"), (ANY_SONAR, "tiny"), (ANY_SONAR, "fast")],
    ids=["tiny", "fast", "any-sonar-tiny", "any-sonar-fast"],
)
def test_bundled_checkpoint_reproduces_bundled_model(tmp_path, folder, name):
    """export-onnx on the repo's checkpoint gives the shipped ONNX model (same metadata, same maps);
    the same for the any-sonar candidates in models/any-sonar/ (their normalisation comes from the
    checkpoint, which records that it was trained with it)."""
    ckpt = folder / f"{name}.pt"
    bundled = BUNDLED_MODEL.with_name(f"{name}.onnx") if folder == CHECKPOINTS else folder / f"{name}.onnx"
    assert ckpt.is_file() and bundled.is_file()
    defaults = read_metadata(bundled).defaults
    names = {"top_k": "--default-top-k", "nms_iou": "--default-nms", "pre_nms": "--default-pre-nms"}
    names.update(rescore="--default-rescore", max_side="--default-max-side", min_side="--default-min-side")
    flags = [f"{names[k]}={v}" for k, v in defaults.items() if k != "fan_only"]
    flags += ["--default-fan-only"] if defaults.get("fan_only") else []
    if "rescorer" in read_metadata(bundled).metadata:
        flags.append(f"--rescorer={folder / f'{name}.rescore.pt'}")
    assert main([str(ckpt), "-o", str(tmp_path / "re.onnx"), "--no-check", *flags]) == 0
    a = Engine(bundled, precision="fp32", layout="blocked")  # the file itself (tiny has an int8 variant)
    b = Engine(tmp_path / "re.onnx", layout="blocked")  # same kernels
    ma, mb = dict(a.model.metadata), dict(b.model.metadata)
    if "rescorer" in ma:  # the file name differs (re.rescore.onnx); the rescorer itself must not
        assert json.loads(ma.pop("rescorer"))["model_id"] == json.loads(mb.pop("rescorer"))["model_id"]
        assert a.second.info.metadata == b.second.info.metadata
        crops = np.random.default_rng(1).uniform(0, 255, (6, 1, a.second.info.size, a.second.info.size))
        feeds = {"crops": crops.astype(np.float32), "extras": np.zeros((6, 3), np.float32)}
        for x, y in zip(a.second.session.run(None, feeds), b.second.session.run(None, feeds)):
            np.testing.assert_allclose(x, y, atol=1e-6)
    assert ma == mb
    frame = np.random.default_rng(0).integers(0, 256, (480, 320)).astype(np.uint8)
    for x, y in zip(a.maps(frame), b.maps(frame)):
        np.testing.assert_allclose(x, y, atol=1e-6)


def test_recommended_defaults_travel_in_the_model(tmp_path):
    ckpt = _checkpoint(tmp_path, "tiny")
    out = tmp_path / "d.onnx"
    assert (
        main([str(ckpt), "-o", str(out), "--no-check", "--default-top-k", "20", "--default-nms", "0.5"]) == 0
    )
    engine = Engine(out)
    assert engine.model.defaults == {"top_k": 20, "nms_iou": 0.5}
    assert engine.default_config().max_side == DEFAULT_MAX_SIDE  # not stored: the runtime's fallback
    cfg = engine.default_config()
    assert (cfg.top_k, cfg.nms_iou) == (20, 0.5)
    assert len(engine.propose(np.full((240, 200), 30, np.uint8))) == 20
    assert engine.default_config(nms_iou=0.3).nms_iou == 0.3
    thr = engine.default_config(threshold=0.5)
    assert thr.top_k is None and thr.threshold == 0.5
    small = tmp_path / "s.onnx"
    assert main([str(ckpt), "-o", str(small), "--no-check", "--default-max-side", "200"]) == 0
    engine = Engine(small)
    assert engine.model.defaults == {"max_side": 200} and engine.default_config().max_side == 200
    assert engine.factor(480, 320) == 3  # 480 / 3 = 160 <= 200 < 240
    up = tmp_path / "u.onnx"
    assert main([str(ckpt), "-o", str(up), "--no-check", "--default-min-side", "320"]) == 0
    engine = Engine(up)
    assert engine.model.defaults == {"min_side": 320} and engine.default_config().min_side == 320
    assert engine.factor(240, 160) == 1 / 2 and engine.factor(320, 200) == 1
