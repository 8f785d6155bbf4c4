"""``sonar-proposald --config-file FILE.toml`` (runtime/service/config_file.py): keys are the long flag
names, the command line overrides the file, a bad file is one line naming it (and the key)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from sonar_proposals.runtime.errors import ConfigError
from sonar_proposals.runtime.service.config import parse_config

VEHICLE = """\
model = "tiny"
top-k = 50
sonar = ["fls1", "fls2"]
no-multicast-scouting = true
status-period = 2.5
cfg = ["transport/link/tx/lease:3000"]
"""


@pytest.fixture
def vehicle(tmp_path):
    path = tmp_path / "vehicle.toml"
    path.write_text(VEHICLE)
    return path


def test_file_sets_the_flags(vehicle):
    cfg = parse_config(["--config-file", str(vehicle)])
    assert (cfg.model, cfg.top_k, cfg.sonar, cfg.status_period) == ("tiny", 50, ("fls1", "fls2"), 2.5)
    assert cfg.no_multicast_scouting and cfg.cfg == ("transport/link/tx/lease:3000",)
    assert cfg.config_file == str(vehicle) and cfg.threads == 1 and not cfg.demo  # the rest: defaults


def test_command_line_overrides_the_file(vehicle):
    argv = ["--top-k", "7", "--sonar", "x", "--config-file", str(vehicle), "--status-period=1"]
    cfg = parse_config(argv)
    assert (cfg.top_k, cfg.sonar, cfg.status_period) == (7, ("x",), 1.0)  # a list is replaced, not extended
    assert cfg.model == "tiny" and cfg.cfg == ("transport/link/tx/lease:3000",)  # not given: the file's


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("topk = 3\n", "unknown key 'topk'"),
        ("top_k = 3\n", "unknown key 'top_k'"),
        ("config-file = 'other.toml'\n", "unknown key 'config-file'"),
        ("[zenoh]\nmode = 'client'\n", "unknown key 'zenoh'"),
        ("top-k = 0\n", "key top-k: must be >= 1, got 0"),
        ("demo = 'yes'\n", "key 'demo' must be true or false"),
        ("model = ['a', 'b']\n", "key 'model' must be a string or a number"),
        ("mode = 'satellite'\n", "key mode: invalid choice: 'satellite'"),
        ("top-k = [\n", "not valid TOML"),
    ],
)
def test_bad_file_names_the_file_and_the_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        parse_config(["--config-file", str(path)])
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value)


def test_daemon_reports_a_bad_file_in_one_line_and_exits_2(tmp_path):
    path = tmp_path / "vehicle.toml"
    path.write_text(VEHICLE + "treshold = 0.5\n")
    proc = subprocess.run(
        [sys.executable, "-m", "sonar_proposals.runtime.service", "--config-file", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.splitlines() == [f"sonar-proposald: error: {path}: unknown key 'treshold' (keys are the "
                                        "flags' long names, e.g. 'top-k')"]  # fmt: skip
    missing = subprocess.run(
        [sys.executable, "-m", "sonar_proposals.runtime.service", "--config-file", str(tmp_path / "no.toml")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert missing.returncode == 2 and missing.stderr.strip().endswith("no.toml: config file not found")


def test_example_vehicle_file_is_valid():
    from pathlib import Path

    example = Path(__file__).resolve().parents[3] / "deploy" / "sonar-proposald.toml"
    cfg = parse_config(["--config-file", str(example)])
    assert (cfg.mode, cfg.connect, cfg.sonar, cfg.log_format) == (
        "client",
        ("tcp/127.0.0.1:7447",),
        ("fls1",),
        "json",
    )
