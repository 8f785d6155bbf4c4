"""ServiceConfig and the command line of sonar-proposald (runtime/service/config.py)."""

from __future__ import annotations

import dataclasses
import json

import pytest
from sonar_proposals.runtime.errors import ConfigError
from sonar_proposals.runtime.service.config import ServiceConfig, build_parser
from sonar_proposals.runtime.service.main import zenoh_config


def test_config_maps_argparse_one_to_one():
    argv = ["-m", "client", "-e", "tcp/127.0.0.1:1", "--zenoh", "tcp/127.0.0.1:2", "--cfg", "a:1"]
    argv += ["--top-k", "7", "--nms", "0.5", "--threads", "2", "--prefix", "lab/x", "--sonar", "a"]
    argv += ["--sonar", "b", "--service-id", "s1", "--status-period", "0.5", "--log-format", "json"]
    argv += ["--log-level", "debug", "--demo", "--demo-rate", "2", "--max-frames", "3", "--precision", "fp32"]
    ns = build_parser().parse_args(argv)
    cfg = ServiceConfig.from_args(ns)
    assert set(vars(ns)) == set(ServiceConfig.__dataclass_fields__)
    assert cfg.connect == ("tcp/127.0.0.1:1", "tcp/127.0.0.1:2") and cfg.cfg == ("a:1",)
    assert (cfg.top_k, cfg.threshold, cfg.nms, cfg.threads, cfg.prefix) == (7, None, 0.5, 2, "lab/x")
    assert cfg.sonars == ("a", "b", "demo") and cfg.effective_service_id == "s1"
    assert (cfg.log_format, cfg.log_level, cfg.demo_rate, cfg.max_frames) == ("json", "DEBUG", 2.0, 3)
    assert cfg.precision == "fp32"
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.top_k = 1  # type: ignore[misc]
    default = ServiceConfig.from_args(build_parser().parse_args([]))
    assert default.sonars == () and default.threads == 1 and default.status_period == 1.0
    assert default.precision == "auto"
    assert default.effective_service_id.startswith("proposald-")
    conf = zenoh_config(ServiceConfig(mode="client", connect=("tcp/127.0.0.1:1",)))
    assert json.loads(conf.get_json("connect/retry"))["period_max_ms"] == 1000  # the service's back-off
    assert "client" in conf.get_json("mode") and "127.0.0.1:1" in conf.get_json("connect/endpoints")


@pytest.mark.parametrize(
    "argv",
    [["--top-k", "0"], ["--threshold", "2"], ["--prefix", "a*"], ["--sonar", "a/b"], ["--status-period", "0"]]
    + [["--log-format", "xml"], ["--threads", "0"], ["--precision", "int4"], ["--bogus"]],
)
def test_bad_flags_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(argv)
    assert exc.value.code == 2


@pytest.mark.parametrize(
    "field, value, problem",
    [
        ("threads", 0, r"threads must be 1\.\.64, got 0"),
        ("threads", 65, r"threads must be 1\.\.64, got 65"),
        ("status_period", 0.0, "status_period must be > 0, got 0.0"),
        ("demo_rate", -1.0, "demo_rate must be > 0, got -1.0"),
        ("log_format", "xml", "log_format must be one of"),
        ("max_frames", 0, "max_frames must be >= 1 or None, got 0"),
        ("precision", "int4", "precision must be one of .*'int8'.*, got 'int4'"),
    ],
)
def test_config_built_in_code_is_validated(field, value, problem):
    with pytest.raises(ConfigError, match=problem):
        ServiceConfig(**{field: value})


def test_max_side_flag_sets_the_working_size():
    from sonar_proposals.runtime.engine import Engine
    from sonar_proposals.runtime.service.app import Service

    engine = Engine("fast")
    for argv, want in (
        ([], engine.default_config().max_side),
        (["--max-side", "0"], None),
        (["--max-side", "512"], 512),
    ):
        cfg = ServiceConfig.from_args(build_parser().parse_args(argv))
        assert Service(cfg, engine).proposal_config.max_side == want
    for argv, want in (([], 320), (["--min-side", "0"], None), (["--min-side", "400"], 400)):
        cfg = ServiceConfig.from_args(build_parser().parse_args(argv))
        assert Service(cfg, engine).proposal_config.min_side == want


def test_precision_reaches_every_workers_engine():
    from sonar_proposals.runtime.errors import ModelError
    from sonar_proposals.runtime.service.main import load_engines

    for precision in ("fp32", "int8"):
        engines = load_engines(ServiceConfig(model="tiny", threads=2, precision=precision))
        assert [e.info.precision for e in engines] == [precision, precision]
        assert engines[0].model_id.startswith(
            "tiny-grid21-v1-int8+" if precision == "int8" else "tiny-grid21-v1+"
        )
    with pytest.raises(ModelError, match=r"fast\.int8\.onnx: int8 variant not found"):
        load_engines(ServiceConfig(model="fast", precision="int8"))
