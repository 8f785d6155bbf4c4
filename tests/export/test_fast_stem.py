"""The ``stride`` stem of ``fast`` (export/networks.py): a stride-2 first convolution instead of the first
max pooling; same layers and parameters as ``pool``, patch and dense forms agree (the exported form:
tests/export/test_fast_separable.py)."""

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from sonar_proposals.export.networks import ModelConfig, build_model, cell_logits, count_parameters  # noqa: E402
from sonar_proposals.runtime.errors import ConfigError  # noqa: E402
from sonar_proposals.runtime.windows import WindowConfig  # noqa: E402

WIN = WindowConfig.grid(sizes=(24, 40), aspects=(0.5, 1.0, 2.0))
POOL = ModelConfig(
    arch="fast", num_outputs=WIN.num_shapes, channels=(6, 6, 8, 4), fc_hidden=8, head="separable", rank=3
)
STRIDE = dataclasses.replace(POOL, stem="stride")


def test_config_round_trip_and_errors():
    assert ModelConfig.from_dict(STRIDE.to_dict()) == STRIDE and STRIDE.to_dict()["stem"] == "stride"
    assert "stem" not in POOL.to_dict()  # files written before the stem existed stay identical
    assert count_parameters(build_model(STRIDE)) == count_parameters(build_model(POOL))
    with pytest.raises(ConfigError, match="stem"):
        dataclasses.replace(POOL, stem="conv")
    with pytest.raises(ConfigError, match="stem"):
        ModelConfig(arch="tiny", num_outputs=1, stem="stride")


def test_pool_weights_load_and_the_first_conv_has_stride_2():
    pool, stride = build_model(POOL), build_model(STRIDE)
    stride.load_state_dict(pool.state_dict())  # same layer names and shapes
    assert stride.features[0].stride == (2, 2) and isinstance(stride.features[4], torch.nn.Identity)
    with torch.no_grad():
        for h, w in ((96, 96), (97, 101), (99, 98), (5, 7)):  # odd sizes too: the pooling stem's maps
            assert (
                stride.features(torch.zeros(1, 1, h, w)).shape == pool.features(torch.zeros(1, 1, h, w)).shape
            )
        # on even sizes the one-sided padding is the symmetric one (its bottom row is never read)
        x = torch.randn(1, 1, 40, 36)
        sym = torch.nn.functional.conv2d(x, stride.features[0].weight, stride.features[0].bias, 2, 1)
        np.testing.assert_allclose(stride.features[0](x), sym, atol=1e-6)


def test_dense_form_equals_patch_form():
    torch.manual_seed(1)
    m = build_model(STRIDE).eval()
    level = torch.randn(1, 1, 120, 136)
    with torch.no_grad():
        logits = m.dense(level)
        assert logits.shape[1:] == (WIN.num_shapes, 120 // 4 - 23, 136 // 4 - 23)
        rows, cols = logits.shape[2:]
        r, c = torch.meshgrid(torch.arange(rows), torch.arange(cols), indexing="ij")
        ref = cell_logits(m, level, r.reshape(-1), c.reshape(-1))
        np.testing.assert_allclose(logits[0].permute(1, 2, 0).reshape(-1, ref.shape[1]), ref, atol=1e-4)
