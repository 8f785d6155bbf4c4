"""The separable ``fast`` head: Conv(rank, 24x1) then Conv(H, 1x24); patch, dense and exported forms agree,
and the SVD / narrowing warm starts (export/networks.py) do what they say."""

import dataclasses
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from sonar_proposals.export.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402
from sonar_proposals.export.cli import main  # noqa: E402
from sonar_proposals.export.networks import (  # noqa: E402
    ModelConfig,
    build_model,
    cell_logits,
    count_parameters,
    factorised_head,
    narrowed_backbone,
)
from sonar_proposals.runtime.engine import Engine  # noqa: E402
from sonar_proposals.runtime.errors import ConfigError  # noqa: E402
from sonar_proposals.runtime.windows import WindowConfig, padded_levels  # noqa: E402

WIN = WindowConfig.grid(sizes=(24, 40), aspects=(0.5, 1.0, 2.0))
FULL = ModelConfig(arch="fast", num_outputs=WIN.num_shapes, channels=(6, 6, 8, 4), fc_hidden=8)
SEP = dataclasses.replace(FULL, head="separable", rank=3)


def test_config_and_parameter_count():
    k = WIN.num_shapes
    backbone = (9 * 6 + 6) + (6 * 6 + 6) + (9 * 6 * 8 + 8) + (8 * 4 + 4)
    # vertical Conv(3, 24x1) from 4 channels without bias, horizontal Conv(8, 1x24) from 3, Conv(K, 1x1)
    assert count_parameters(build_model(SEP)) == backbone + 4 * 24 * 3 + (3 * 24 * 8 + 8) + (8 * k + k)
    assert ModelConfig.from_dict(SEP.to_dict()) == SEP
    assert "head" not in FULL.to_dict() and SEP.to_dict()["head"] == "separable"  # old files unchanged
    for bad in (dict(head="separable"), dict(rank=2), dict(head="diagonal", rank=2)):
        with pytest.raises(ConfigError):
            dataclasses.replace(FULL, **bad)
    with pytest.raises(ConfigError, match="needs --arch fast"):
        ModelConfig(arch="tiny", num_outputs=3, head="separable", rank=2)


def test_dense_form_equals_patch_form():
    torch.manual_seed(1)
    m = build_model(SEP).eval()
    level = torch.randn(1, 1, 120, 136)
    with torch.no_grad():
        logits = m.dense(level)  # (1, K, R, C)
        assert logits.shape[1:] == (WIN.num_shapes, 120 // 4 - 23, 136 // 4 - 23)
        rows, cols = logits.shape[2:]
        r, c = torch.meshgrid(torch.arange(rows), torch.arange(cols), indexing="ij")
        ref = cell_logits(m, level, r.reshape(-1), c.reshape(-1))  # (R*C, K), the FC form
        np.testing.assert_allclose(logits[0].permute(1, 2, 0).reshape(-1, ref.shape[1]), ref, atol=1e-4)


def test_factorised_head_is_the_full_head_at_full_rank_and_its_best_low_rank_approximation():
    torch.manual_seed(2)
    full = build_model(FULL).eval()
    x = torch.randn(3, 1, 96, 96)
    for rank in (4 * 24, 5):  # full rank: C*24 = 96 (C = 4 < H = 8)
        sep = build_model(dataclasses.replace(FULL, head="separable", rank=rank)).eval()
        sep.load_state_dict(factorised_head(full.state_dict(), rank))
        w = full.hidden.weight.detach()  # (H, C, 24, 24) rebuilt from the two factors
        a, b = (
            sep.vertical.weight[..., 0].detach(),
            sep.hidden.weight[:, :, 0].detach(),
        )  # (r, C, y), (H, r, x)
        rebuilt = torch.einsum("rcy,hrx->hcyx", a, b)
        m = w.permute(1, 2, 0, 3).reshape(96, 192)
        s = torch.linalg.svdvals(m)
        err = float(((rebuilt - w) ** 2).sum().sqrt())
        assert err == pytest.approx(float((s[rank:] ** 2).sum().sqrt()), abs=1e-4)  # Eckart-Young
        if rank == 96:
            with torch.no_grad():
                np.testing.assert_allclose(sep(x), full(x), atol=1e-5)
    with pytest.raises(ConfigError, match="exceeds the head's full rank 96"):
        factorised_head(full.state_dict(), 97)


def test_narrowed_backbone_keeps_the_strongest_channels():
    state = build_model(FULL).state_dict()
    with torch.no_grad():
        for key in ("features.0", "features.2", "features.5", "features.7"):
            state[f"{key}.weight"].fill_(1.0)
        state["features.0.weight"][4] *= 3  # conv 0's channels 4 and 1 weigh most
        state["features.0.weight"][1] *= 2
        state["features.5.weight"][:, 0] *= 5  # and conv 1's channel 0 is read most by conv 2
    out = narrowed_backbone(state, (2, 1, 8, 4))
    assert out["features.0.weight"].shape == (2, 1, 3, 3) and out["features.2.weight"].shape == (1, 2, 1, 1)
    np.testing.assert_array_equal(out["features.0.weight"][:, 0, 0, 0], [2.0, 3.0])  # channels 1, 4 in order
    np.testing.assert_array_equal(out["features.5.weight"][0, :, 0, 0], [5.0])  # conv 1's channel 0 kept
    assert out["features.5.weight"].shape == (8, 1, 3, 3) and out["features.7.weight"].shape == (4, 8, 1, 1)
    model = build_model(dataclasses.replace(FULL, channels=(2, 1, 8, 4)))
    model.load_state_dict(out)
    with pytest.raises(ConfigError, match="cannot narrow"):
        narrowed_backbone(state, (6, 6, 8, 2))


@pytest.mark.parametrize("stem, smooth", [("pool", 0.0), ("stride", 0.0), ("pool", 0.7), ("stride", 0.7)])
def test_export_is_exact(tmp_path, capsys, stem, smooth):
    """Also for the stride-2 stem (tests/export/test_fast_stem.py) and a smoothed input
    (tests/export/test_smooth.py), at odd and small frame sizes."""
    torch.manual_seed(0)
    cfg = dataclasses.replace(SEP, stem=stem, smooth=smooth)
    model = build_model(cfg)
    path = tmp_path / "sep.pt"
    save_checkpoint(path, model, cfg, WIN, {"mean": 40.0, "std": 25.0}, {}, {}, "test-sep")
    assert main([str(path), "-o", str(tmp_path / "s.onnx")]) == 0
    out = capsys.readouterr().out
    diffs = [
        float(ln.rsplit("max abs diff ", 1)[1].split()[0])
        for ln in out.splitlines()
        if ln[:3] in ("(a)", "(b)")
    ]
    assert len(diffs) == 2 and max(diffs) < 1e-5
    engine = Engine(tmp_path / "s.onnx")
    assert json.loads(engine.info.metadata["model_config"]).get("smooth", 0.0) == smooth  # the file says so
    for shape in ((241, 203), (97, 131), (193, 195)):  # odd and small frames keep the window geometry
        p = engine.propose(np.zeros(shape, np.uint8))
        assert len(p) > 0 and np.all(p.boxes[:, 2] <= shape[1]) and np.all(p.boxes[:, 3] <= shape[0])
    frame = np.random.default_rng(0).integers(0, 256, (240, 200)).astype(np.uint8)
    _, outs = engine._run(frame)
    model, _, windows, _ = load_checkpoint(path)
    lv = torch.from_numpy((padded_levels(frame.astype(np.float32), windows)[0] - 40.0) / 25.0)[None, None]
    with torch.no_grad():
        np.testing.assert_allclose(outs[0], torch.sigmoid(model.dense(lv.float())).numpy(), atol=1e-5)
