"""``--ros2``'s flags and options without processes (runtime/service/config.py, ros.py), and the test peer's
helpers (conftest.py) against vectors captured from a real ROS 2 node."""

from __future__ import annotations

import os
import struct
import subprocess
import sys

import pytest
from sonar_proposals.runtime.errors import ConfigError
from sonar_proposals.runtime.service.config import ROS_INPUT_TYPES, ServiceConfig, parse_config
from sonar_proposals.runtime.service.ros import INPUT_TYPES, RosOptions, sonar_id_of_topic


def test_peer_helpers_reproduce_the_captured_vectors(ros):
    att = bytes.fromhex(ros.TALKER_ATTACHMENT)
    assert ros.gid(ros.TALKER_TOKEN).hex() == "31b1bb10e2fda68e3b7018e216540748"
    assert ros.make_attachment(3, struct.unpack_from("<q", att, 8)[0], ros.gid(ros.TALKER_TOKEN)) == att
    store = ros.typestore()
    assert {t: store.hash_rihs01(t) for t in ros.HASHES} == ros.HASHES


def test_ros_flags_map_one_to_one(monkeypatch):
    cfg = parse_config(
        "--ros2 --ros-domain 9 --ros-input /auv/fls --ros-input-type projected --ros-output /auv/props "
        "--ros-node fls_props --ros-namespace /auv --ros-sonar-id oculus --ros-geometry 100,200,0.05".split()
    )
    assert (cfg.ros2, cfg.ros_domain, cfg.ros_input, cfg.ros_input_type) == (True, 9, "/auv/fls", "projected")
    assert (cfg.ros_output, cfg.ros_node, cfg.ros_namespace, cfg.ros_sonar_id) == (
        "/auv/props",
        "fls_props",
        "/auv",
        "oculus",
    )
    assert cfg.ros_geometry.apex_y == 200.0
    opts = RosOptions.from_config(cfg)
    assert (opts.domain, opts.input_type, opts.sonar_id) == (
        9,
        "marine_acoustic_msgs/msg/ProjectedSonarImage",
        "oculus",
    )
    assert set(INPUT_TYPES) == set(ROS_INPUT_TYPES)
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    d = RosOptions.from_config(parse_config(["--ros2"]))
    assert (d.domain, d.input_topic, d.output_topic, d.sonar_id) == (
        42,
        "/sonar/image",
        "/sonar/detections",
        "sonar.image",
    )
    assert d.node == "sonar_proposald" and d.input_type == "sensor_msgs/msg/Image" and d.geometry is None
    monkeypatch.setenv("ROS_DOMAIN_ID", "x")
    with pytest.raises(ConfigError, match="ROS_DOMAIN_ID"):
        RosOptions.from_config(parse_config(["--ros2"]))


def test_sonar_id_of_topic():
    assert sonar_id_of_topic("/sonar/image") == "sonar.image"
    assert sonar_id_of_topic("/fls") == "fls"


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("ros_input", "sonar/image", "absolute"),
        ("ros_output", "/a//b", "bad part"),
        ("ros_node", "9lives", "node name"),
        ("ros_namespace", "auv", "namespace"),
        ("ros_input_type", "polar", "ros_input_type"),
        ("ros_domain", 300, "ros_domain"),
        ("ros_sonar_id", "a/b", "ros_sonar_id"),
    ],
)
def test_bad_ros_config_in_code(field, value, match):
    with pytest.raises(ConfigError, match=match):
        ServiceConfig(**{field: value})


@pytest.mark.parametrize(
    "flags, match",
    [
        ("--ros-domain 233", "--ros-domain"),
        ("--ros-input image", "--ros-input"),
        ("--ros-input-type polar", "--ros-input-type"),
        ("--ros-node a-b", "--ros-node"),
    ],
)
def test_bad_ros_flags_exit_2(flags, match, capsys):
    with pytest.raises(SystemExit) as exc:
        parse_config(["--ros2", *flags.split()])
    assert exc.value.code == 2 and match in capsys.readouterr().err


def test_bad_ros_domain_env_is_one_line_exit_2(ros):
    env = dict(os.environ, ROS_DOMAIN_ID="seven")
    r = subprocess.run(
        [sys.executable, "-m", ros.DAEMON, "--ros2"], env=env, capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "sonar-proposald: error: ROS_DOMAIN_ID must be an integer 0..232, got 'seven'"
    ]
