"""--rescore on the command lines that run the engine (service, sonar-detect)."""

import pytest
from sonar_proposals.runtime.detect import parse_args as detect_args
from sonar_proposals.runtime.service.config import parse_config


def test_service_rescore_flag(capsys):
    assert parse_config([]).rescore is None and parse_config([]).pre_nms is None  # the model's defaults
    assert parse_config(["--rescore", "0"]).rescore == 0
    assert parse_config(["--rescore", "50", "--pre-nms", "3000"]).pre_nms == 3000
    with pytest.raises(SystemExit) as exc:
        parse_config(["--rescore", "-1"])
    assert exc.value.code == 2 and "--rescore: must be >= 0, got -1" in capsys.readouterr().err


def test_detect_rescore_flag(capsys):
    assert detect_args(["--images", "x"]).rescore is None
    assert detect_args(["--images", "x", "--rescore", "7"]).rescore == 7
    with pytest.raises(SystemExit) as exc:
        detect_args(["--images", "x", "--rescore", "many"])
    assert exc.value.code == 2 and "expected an integer, got 'many'" in capsys.readouterr().err
