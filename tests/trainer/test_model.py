import pytest

torch = pytest.importorskip("torch")

from sonar_proposals.export.model import ModelConfig, build_model, count_parameters, default_config  # noqa: E402


def test_parameter_counts():
    tiny = build_model(default_config("tiny", 1))
    # conv 1->24 3x3, 24->24 1x1, 24->24 3x3, 24->24 1x1, FC 24*24*24 -> 1
    assert count_parameters(tiny) == 240 + 600 + 5208 + 600 + 13825 == 20473
    lenet = build_model(default_config("lenet", 1))
    # conv 1->32 5x5, 32->32 5x5, FC 32*24*24 -> 96, FC 96 -> 1
    assert count_parameters(lenet) == 832 + 25632 + (18432 * 96 + 96) + 97
    assert (
        count_parameters(build_model(default_config("tiny", 21))) == 240 + 600 + 5208 + 600 + 13824 * 21 + 21
    )


@pytest.mark.parametrize("arch", ["tiny", "lenet"])
def test_output_range_and_shape(arch):
    m = build_model(default_config(arch, 5)).eval()
    x = torch.randn(3, 1, 96, 96) * 50
    y = m(x)
    assert y.shape == (3, 5) and float(y.min()) >= 0 and float(y.max()) <= 1


def test_config_validation_and_round_trip():
    cfg = ModelConfig(arch="tiny", num_outputs=3, channels=(8, 8, 16, 4))
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown arch"):
        ModelConfig(arch="resnet")
    with pytest.raises(ValueError, match="needs 2 positive channel counts"):
        ModelConfig(arch="lenet", channels=(1, 2, 3, 4))
