"""The rescoring stage: export (export/rescore_network.py), loading and re-ranking in the engine."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from sonar_proposals.export.checkpoint import save_checkpoint  # noqa: E402
from sonar_proposals.export.cli import main  # noqa: E402
from sonar_proposals.export.networks import ModelConfig, build_model  # noqa: E402
from sonar_proposals.export.rescore_network import (  # noqa: E402
    RescoreConfig,
    RescoreGraph,
    RescoreNet,
    load_rescorer,
    save_rescorer,
)
from sonar_proposals.runtime.boxes import nms  # noqa: E402
from sonar_proposals.runtime.contract import rescore_extras  # noqa: E402
from sonar_proposals.runtime.crops import crop_boxes  # noqa: E402
from sonar_proposals.runtime.engine import Engine, ProposalConfig  # noqa: E402
from sonar_proposals.runtime.errors import ConfigError, ModelError  # noqa: E402
from sonar_proposals.runtime.loader import bundled_models  # noqa: E402
from sonar_proposals.runtime.rescore import refine_boxes  # noqa: E402
from sonar_proposals.runtime.synth import synth_frame  # noqa: E402
from sonar_proposals.runtime.windows import WindowConfig  # noqa: E402

WIN = WindowConfig.grid(sizes=(24, 40), aspects=(0.5, 1.0, 2.0))
NORM = {"mean": 40.0, "std": 25.0}


def _pair(tmp_path, rescore_default=8, box_deltas=True):
    torch.manual_seed(0)
    cfg = ModelConfig(arch="fast", num_outputs=WIN.num_shapes, channels=(6, 6, 8, 4), fc_hidden=8)
    save_checkpoint(tmp_path / "s1.pt", build_model(cfg), cfg, WIN, NORM, {"source": "test"}, {}, "test-s1")
    net = RescoreNet(RescoreConfig(size=8, channels=(4, 4), hidden=6, box_deltas=box_deltas))
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(3.0)  # spread the scores so that the order changes
    save_rescorer(tmp_path / "rs.pt", net, NORM, {"source": "test"}, {}, "test-rs")
    out = tmp_path / "m.onnx"
    flags = ["--rescorer", str(tmp_path / "rs.pt"), "--default-rescore", str(rescore_default)]
    assert main([str(tmp_path / "s1.pt"), "-o", str(out), "--no-check", *flags]) == 0
    return out, net.eval()


def test_export_writes_the_rescorer_beside_the_model(tmp_path, capsys):
    out, _ = _pair(tmp_path)
    text = capsys.readouterr().out
    assert (tmp_path / "m.rescore.onnx").is_file() and "rescorer test-rs" in text
    err = float(text.split("onnxruntime vs torch: max abs diff ")[1].split()[0])
    assert err < 1e-5
    engine = Engine(out)
    assert engine.second is not None and engine.second.info.size == 8
    assert json.loads(engine.model.metadata["rescorer"])["file"] == "m.rescore.onnx"
    assert engine.default_config().rescore == 8


def test_a_rescorer_given_to_an_exported_model_makes_the_same_files_as_the_checkpoint(tmp_path, capsys):
    import onnx

    out, _ = _pair(tmp_path)  # s1.pt exported with rs.pt: m.onnx, m.rescore.onnx
    s1 = tmp_path / "s1.onnx"  # the first stage alone, some defaults of its own
    assert main([str(tmp_path / "s1.pt"), "-o", str(s1), "--no-check", "--default-pre-nms", "300"]) == 0
    given = tmp_path / "given.onnx"
    argv = [str(s1), "--rescorer", str(tmp_path / "rs.pt"), "--default-rescore", "8", "-o", str(given)]
    assert main(argv) == 0
    a, b = onnx.load(str(out)), onnx.load(str(given))
    assert a.graph.SerializeToString() == b.graph.SerializeToString()  # the same network
    ma = {p.key: p.value for p in a.metadata_props}
    mb = {p.key: p.value for p in b.metadata_props}
    assert json.loads(mb.pop("rescorer")) == {"file": "given.rescore.onnx", "model_id": "test-rs"}
    ma.pop("rescorer")
    assert json.loads(mb["defaults"]) == {"pre_nms": 300, "rescore": 8}  # its own, and the one given
    assert json.loads(ma.pop("defaults")) == {"rescore": 8}
    mb.pop("defaults")
    assert ma == mb
    ra = onnx.load(str(tmp_path / "m.rescore.onnx"))
    rb = onnx.load(str(tmp_path / "given.rescore.onnx"))
    assert ra.graph.SerializeToString() == rb.graph.SerializeToString()
    frame = synth_frame(3).image
    cfg = ProposalConfig(top_k=20, nms_iou=0.5, rescore=8)
    pa, pb = (
        Engine(out, layout="blocked").propose(frame, cfg),
        Engine(given, layout="blocked").propose(frame, cfg),
    )
    assert np.array_equal(pa.boxes, pb.boxes) and np.array_equal(pa.scores, pb.scores)
    # a model with no defaults of its own, written into a folder not yet there
    bare = tmp_path / "bare.onnx"
    assert main([str(tmp_path / "s1.pt"), "-o", str(bare), "--no-check"]) == 0
    deep = tmp_path / "new" / "dir" / "d.onnx"
    assert main([str(bare), "--rescorer", str(tmp_path / "rs.pt"), "-o", str(deep)]) == 0
    assert Engine(deep).second is not None and Engine(deep).model.defaults == {}
    # the defaults given win over the model's own
    again = tmp_path / "again.onnx"
    assert (
        main(
            [str(given), "--rescorer", str(tmp_path / "rs.pt"), "--default-pre-nms", "500", "-o", str(again)]
        )
        == 0
    )
    assert Engine(again).default_config().pre_nms == 500 and Engine(again).default_config().rescore == 8
    capsys.readouterr()
    (tmp_path / "s1.int8.onnx").write_bytes(s1.read_bytes())
    for argv, msg in (
        ([str(s1), "--rescorer", str(tmp_path / "rs.pt")], "give -o, another file"),
        ([str(s1), "--rescorer", str(tmp_path / "rs.pt"), "-o", str(s1)], "give -o, another file"),
        ([str(tmp_path / "s1.int8.onnx"), "--rescorer", str(tmp_path / "rs.pt"), "-o", str(again)], "int8"),
    ):
        assert main(argv) == 1
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and msg in err, err
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    assert main([str(tmp_path / "junk.onnx"), "--rescorer", str(tmp_path / "rs.pt"), "-o", str(again)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "junk.onnx" in err, err


@pytest.mark.parametrize("box_deltas", [False, True])
def test_engine_reranks_the_best_proposals_by_the_rescorer(tmp_path, box_deltas):
    out, net = _pair(tmp_path, box_deltas=box_deltas)
    engine = Engine(out)
    frame = synth_frame(3).image
    plain = engine.propose(frame, ProposalConfig(top_k=40, nms_iou=0.5, rescore=0))
    got = engine.propose(frame, ProposalConfig(top_k=5, nms_iou=0.5, rescore=8))
    # By hand: the rescorer's torch graph on the first 8 plain proposals, sorted (refined and
    # suppressed again at the NMS IoU when the rescorer has deltas), then cut to 5.
    crops = torch.from_numpy(crop_boxes(frame.astype(np.float32), plain.boxes[:8], 8, 1.5))[:, None]
    extras = torch.from_numpy(rescore_extras(plain.boxes[:8], plain.scores[:8]))
    with torch.no_grad():
        want = RescoreGraph(net, NORM["mean"], NORM["std"])(crops, extras)
    if box_deltas:
        want, deltas = want[0].numpy(), want[1].numpy()
        boxes = refine_boxes(plain.boxes[:8], deltas, frame.shape)
        assert np.abs(boxes - plain.boxes[:8]).max() > 1  # the boxes did move
        kept = nms(boxes, want, 0.5)
        by_score = np.argsort(-want, kind="stable")
        full = np.concatenate([kept, [i for i in by_score if i not in kept]])  # duplicates demoted
    else:
        want, boxes = want.numpy(), plain.boxes[:8]
        full = np.argsort(-want, kind="stable")
    order = full[:5]
    np.testing.assert_allclose(got.boxes, boxes[order], atol=1e-4)
    np.testing.assert_allclose(got.scores, np.minimum.accumulate(want[order]), atol=1e-5)
    assert not np.array_equal(order, np.arange(5))  # the rescorer did change the order
    assert np.all(np.diff(got.scores) <= 0)
    longer = engine.propose(frame, ProposalConfig(top_k=20, nms_iou=0.5, rescore=8))
    np.testing.assert_allclose(longer.boxes[:8], boxes[full], atol=1e-4)  # the head is a permutation
    np.testing.assert_allclose(longer.boxes[8:], plain.boxes[8:20])  # the tail keeps its order


def test_missing_or_foreign_rescorer_is_a_clear_error(tmp_path):
    out, _ = _pair(tmp_path)
    (tmp_path / "m.rescore.onnx").rename(tmp_path / "gone.onnx")
    with pytest.raises(ModelError, match="m.rescore.onnx: rescorer file not found"):
        Engine(out)
    (tmp_path / "m.rescore.onnx").write_bytes(out.read_bytes())  # a proposal model, not a rescorer
    with pytest.raises(ModelError, match="not a sonar-proposals rescorer"):
        Engine(out)


def test_rescorer_checkpoint_errors(tmp_path):
    from sonar_proposals.export.errors import CheckpointError

    with pytest.raises(CheckpointError, match="no such rescorer checkpoint"):
        load_rescorer(tmp_path / "none.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_rescorer(tmp_path / "junk.pt")
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a sonar-proposals rescorer checkpoint"):
        load_rescorer(tmp_path / "other.pt")


def test_default_rescore_needs_a_rescorer(tmp_path, capsys):
    torch.manual_seed(0)
    cfg = ModelConfig(arch="fast", num_outputs=WIN.num_shapes, channels=(6, 6, 8, 4), fc_hidden=8)
    save_checkpoint(tmp_path / "s1.pt", build_model(cfg), cfg, WIN, NORM, {}, {}, "t")
    assert main([str(tmp_path / "s1.pt"), "-o", str(tmp_path / "x.onnx"), "--default-rescore", "5"]) == 1
    assert "--default-rescore needs --rescorer" in capsys.readouterr().err


def test_config_checks_and_bundled_listing():
    with pytest.raises(ConfigError, match="crop size 10 must be divisible by 2"):
        RescoreConfig(size=10, channels=(4, 4))
    with pytest.raises(ConfigError, match="rescore must be >= 0"):
        ProposalConfig(rescore=-1)
    assert all("." not in name for name in bundled_models())  # NAME.rescore.onnx is not a model


def test_rescorer_name_must_be_a_file_beside_the_model(tmp_path):
    out, _ = _pair(tmp_path)
    import onnx

    proto = onnx.load(str(out))
    for p in proto.metadata_props:
        if p.key == "rescorer":
            p.value = json.dumps({"file": "../elsewhere.onnx"})
    onnx.save(proto, str(tmp_path / "bad.onnx"))
    with pytest.raises(ModelError, match="must be a plain file name beside the model"):
        Engine(tmp_path / "bad.onnx")


def test_bundled_fast_model_and_rescorer_fit_200_kb():
    """Issue 7's size goal: the default model's files together, fp32."""
    models = bundled_models()
    fast = Engine(models["fast"])
    assert fast.second is not None
    assert models["fast"].stat().st_size + fast.model.rescorer.stat().st_size <= 200_000
    assert fast.model_id == "fast-s8p-v1+fast-rescore-s8pj8n"


WRONG_CROPS = [
    ({"size": 0}, "crop size 0 / context 1.5 out of range"),
    ({"context": 0.0}, "crop size 8 / context 0.0 out of range"),
    ({"size": 16}, "rescorer does not run on 16x16 crops"),
]


@pytest.mark.parametrize("change, match", WRONG_CROPS)
def test_rescorer_with_wrong_crop_metadata_fails_at_load(tmp_path, change, match):
    import onnx

    out, _ = _pair(tmp_path)
    rs = tmp_path / "m.rescore.onnx"
    proto = onnx.load(str(rs))
    for p in proto.metadata_props:
        if p.key == "rescore_config":
            p.value = json.dumps({**json.loads(p.value), **change})
    onnx.save(proto, str(rs))
    with pytest.raises(ModelError, match=match):
        Engine(out)


def test_negative_default_rescore_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main([str(tmp_path / "none.pt"), "--default-rescore", "-1"])
    assert exc.value.code == 2
    assert "--default-rescore: must be >= 0, got -1" in capsys.readouterr().err


def test_many_rescored_proposals_go_through_in_chunks(tmp_path):
    out, _ = _pair(tmp_path)
    engine = Engine(out)
    frame = synth_frame(5).image
    boxes = engine.propose(frame, ProposalConfig(top_k=1200, nms_iou=0.9, rescore=0)).boxes
    scores = np.linspace(0.9, 0.1, len(boxes), dtype=np.float32)
    assert len(boxes) > 1024  # more than two chunks of 512
    whole, refined = engine.second.score(frame.astype(np.float32), boxes, scores)
    part, part_refined = engine.second.score(frame.astype(np.float32), boxes[:300], scores[:300])
    np.testing.assert_allclose(whole[:300], part, atol=1e-6)
    np.testing.assert_allclose(refined[:300], part_refined, atol=1e-4)
