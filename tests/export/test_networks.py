import pytest

torch = pytest.importorskip("torch")

from sonar_proposals.export.networks import ModelConfig, build_model, count_parameters, default_config  # noqa: E402
from sonar_proposals.runtime.errors import ConfigError  # noqa: E402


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


@pytest.mark.parametrize("arch", ["tiny", "lenet", "fast"])
def test_output_is_the_sigmoid_of_the_head(arch):
    """With every weight zero the output is sigmoid(final bias): 0.5, 0.75 and 0.1 for biases 0, ln 3
    and -ln 9, whatever the patch."""
    m = build_model(default_config(arch, 3)).eval()
    with torch.no_grad():
        for p in m.parameters():
            p.zero_()
        final = m.score if arch == "fast" else m.fc
        final.bias.copy_(
            torch.tensor([0.0, float(torch.log(torch.tensor(3.0))), -float(torch.log(torch.tensor(9.0)))])
        )
        x = torch.randn(2, 1, 96, 96) * 50
        y = m(x)
        assert y.shape == (2, 3)
        torch.testing.assert_close(y, torch.tensor([[0.5, 0.75, 0.1]] * 2), atol=1e-6, rtol=0)


def test_config_validation_and_round_trip():
    cfg = ModelConfig(arch="tiny", num_outputs=3, channels=(8, 8, 16, 4))
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match="unknown arch"):
        ModelConfig(arch="resnet")
    with pytest.raises(ConfigError, match="needs 2 positive channel counts"):
        ModelConfig(arch="lenet", channels=(1, 2, 3, 4))
