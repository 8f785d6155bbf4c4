"""``ModelConfig.smooth`` (export/smooth.py): the first convolution of a smoothed input, its kernel
composed with a fixed Gaussian; equal to smoothing first, the same weights as the unsmoothed model
(exported exactly: tests/export/test_fast_separable.py)."""

import dataclasses
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from sonar_proposals.export.checkpoint import save_checkpoint  # noqa: E402
from sonar_proposals.export.networks import ModelConfig, build_model  # noqa: E402
from sonar_proposals.export.smooth import SmoothedConv, gaussian_taps  # noqa: E402
from sonar_proposals.runtime.errors import ConfigError  # noqa: E402
from sonar_proposals.runtime.windows import WindowConfig  # noqa: E402
from sonar_proposals.trainer.warmstart import init_state  # noqa: E402

WIN = WindowConfig.grid(sizes=(24, 40), aspects=(0.5, 1.0, 2.0))
FAST = ModelConfig(
    arch="fast", num_outputs=WIN.num_shapes, channels=(6, 6, 8, 4), fc_hidden=8, head="separable", rank=3
)


def test_taps_by_hand():
    # sigma 0.5: radius ceil(1.0) = 1, weights 1 and e^-2 either side, divided by their sum
    e = math.exp(-2.0)
    np.testing.assert_allclose(
        gaussian_taps(0.5), [e / (1 + 2 * e), 1 / (1 + 2 * e), e / (1 + 2 * e)], rtol=1e-6
    )
    # sigma 0.7: radius ceil(1.4) = 2, weights e^(-k^2 / 0.98)
    w = np.exp(-(np.arange(-2, 3) ** 2) / 0.98)
    np.testing.assert_allclose(gaussian_taps(0.7), w / w.sum(), rtol=1e-6)
    assert gaussian_taps(0.7).sum().item() == pytest.approx(1.0)


@pytest.mark.parametrize("stride", [1, 2])
def test_the_composed_kernel_is_smoothing_first(stride):
    """Inside the frame's outer ring, the same as the input blurred (zeros beyond its edge) and then
    the plain first convolution; the output size is the unsmoothed one's."""
    with torch.no_grad():
        torch.manual_seed(0)
        conv = SmoothedConv(1, 4, 0.7, stride)
        x = torch.rand(1, 1, 41, 30)
        g = gaussian_taps(0.7)
        blurred = torch.nn.functional.conv2d(torch.nn.functional.pad(x, (2, 2, 2, 2)), g.view(1, 1, 1, 5))
        blurred = torch.nn.functional.conv2d(blurred, g.view(1, 1, 5, 1))
        pads = (1, 1, 1, 1) if stride == 1 else (1, 0, 1, 0)  # as Conv2d(padding=1) / StrideConv
        ref = torch.nn.functional.conv2d(
            torch.nn.functional.pad(blurred, pads), conv.weight, conv.bias, stride
        )
        y = conv(x)
    assert y.shape == ref.shape == ((1, 4, 41, 30) if stride == 1 else (1, 4, 20, 15))
    ring = (
        2 if stride == 1 else 1
    )  # the outermost r input pixels differ (the composed kernel reads real ones)
    np.testing.assert_allclose(y[..., ring:-ring, ring:-ring], ref[..., ring:-ring, ring:-ring], atol=1e-6)
    assert conv.kernel().shape == (4, 1, 7, 7)


def test_same_weights_config_round_trip_and_errors():
    smooth = dataclasses.replace(FAST, smooth=0.7, stem="stride")
    plain = dataclasses.replace(FAST, stem="stride")
    assert ModelConfig.from_dict(smooth.to_dict()) == smooth and smooth.to_dict()["smooth"] == 0.7
    assert "smooth" not in plain.to_dict()  # checkpoints written before smoothing stay identical
    a, b = build_model(plain), build_model(smooth)
    assert a.state_dict().keys() == b.state_dict().keys()  # nothing stored: the Gaussian is fixed
    b.load_state_dict(a.state_dict())
    with torch.no_grad():  # a flat input is not changed by smoothing (away from the edge)
        x = torch.full((1, 1, 96, 96), 0.3)
        np.testing.assert_allclose(b.features(x)[..., 2:-2, 2:-2], a.features(x)[..., 2:-2, 2:-2], atol=1e-5)
        noisy = x * (1 + 0.5 * torch.randn_like(x))
        assert b.features[0](noisy).std() < a.features[0](noisy).std()  # the speckle averaged
    tiny = ModelConfig(arch="tiny", num_outputs=3, channels=(4, 4, 4, 2), smooth=0.5)
    assert isinstance(build_model(tiny).features[0], SmoothedConv)
    for bad in (-0.1, 3.5, float("nan"), True):
        with pytest.raises(ConfigError, match="smooth"):
            dataclasses.replace(FAST, smooth=bad)
    with pytest.raises(ConfigError, match="smooth"):
        ModelConfig(arch="lenet", num_outputs=1, channels=(4, 4), smooth=0.5)


def test_a_warm_start_takes_the_unsmoothed_weights(tmp_path):
    path = tmp_path / "plain.pt"
    model = build_model(FAST)
    save_checkpoint(path, model, FAST, WIN, {"mean": 40.0, "std": 25.0}, {}, {}, "plain")
    state = init_state(str(path), dataclasses.replace(FAST, smooth=0.7))
    assert all(torch.equal(state[k], v) for k, v in model.state_dict().items())
