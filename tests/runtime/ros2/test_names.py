"""Key expressions, liveliness tokens and QoS chunks, against hand-written strings and a real capture."""

from __future__ import annotations

import pytest
from sonar_proposals.runtime.errors import ConfigError
from sonar_proposals.runtime.ros2.names import (
    BEST_EFFORT,
    KEEP_ALL,
    MANUAL_BY_TOPIC,
    TRANSIENT_LOCAL,
    Qos,
    data_key,
    data_wildcard,
    dds_type_name,
    domain_from_env,
    endpoint_token,
    mangle,
    node_token,
    validate_topic,
)

IMAGE_HASH = "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
DET_HASH = "RIHS01_214274120007f4a683866481336b70310268cfa107aebe9d594a6acf75bda968"


def test_domain_from_env():
    assert domain_from_env({}) == 0
    assert domain_from_env({"ROS_DOMAIN_ID": ""}) == 0
    assert domain_from_env({"ROS_DOMAIN_ID": " 42 "}) == 42
    assert domain_from_env({"ROS_DOMAIN_ID": "232"}) == 232
    for bad in ("x", "-1", "233", "1.5"):
        with pytest.raises(ConfigError, match="ROS_DOMAIN_ID must be an integer 0..232") as info:
            domain_from_env({"ROS_DOMAIN_ID": bad})
        assert "\n" not in str(info.value)


def test_mangle_and_type_names():
    assert mangle("/chatter") == "%chatter"
    assert mangle("/lyrg/image_raw") == "%lyrg%image_raw"
    assert mangle("/") == "%"
    assert mangle("") == "%"
    assert dds_type_name("sensor_msgs/msg/Image") == "sensor_msgs::msg::dds_::Image_"
    assert dds_type_name("vision_msgs/msg/Detection2DArray") == "vision_msgs::msg::dds_::Detection2DArray_"
    for bad in ("sensor_msgs/Image", "sensor_msgs/srv/Image", "Image"):
        with pytest.raises(ConfigError, match="pkg/msg/Name"):
            dds_type_name(bad)


def test_data_keys():
    assert (
        data_key(0, "/sonar/image", "sensor_msgs/msg/Image", IMAGE_HASH)
        == "0/sonar/image/sensor_msgs::msg::dds_::Image_/" + IMAGE_HASH
    )
    assert data_wildcard(3, "/chatter", "std_msgs/msg/String") == "3/chatter/std_msgs::msg::dds_::String_/*"


@pytest.mark.parametrize(
    "bad", ["sonar/image", "/", "/sonar//image", "/sonar/image/", "/1sonar", "/so nar", ""]
)
def test_bad_topics(bad):
    with pytest.raises(ConfigError, match="ROS topic") as info:
        validate_topic(bad)
    assert "\n" not in str(info.value)


def test_qos_chunks():
    assert Qos().chunk() == "::,10:,:,:,,"
    assert Qos(reliability=BEST_EFFORT, depth=5).chunk() == "2::,5:,:,:,,"
    assert Qos(depth=42).chunk() == "::,:,:,:,,"
    assert Qos(history=KEEP_ALL).chunk() == "::2,10:,:,:,,"
    assert Qos(durability=TRANSIENT_LOCAL, depth=1).chunk() == ":1:,1:,:,:,,"
    assert Qos(deadline=(1, 500), lifespan=(0, 20)).chunk() == "::,10:1,500:0,20:,,"
    assert Qos(liveliness=MANUAL_BY_TOPIC, liveliness_lease=(2, 0)).chunk() == "::,10:,:,:3,2,0"


@pytest.mark.parametrize(
    "kwargs",
    [
        {"reliability": 0},
        {"durability": 3},
        {"history": 5},
        {"depth": -1},
        {"depth": 0},
        {"deadline": (1, 10**9)},
    ],
)
def test_bad_qos(kwargs):
    with pytest.raises(ConfigError, match="QoS"):
        Qos(**kwargs)


def test_node_and_endpoint_tokens_hand_written():
    assert node_token(7, "abc123", 3, "/auv", "proposald") == "@ros2_lv/7/abc123/3/3/NN/%/%auv/proposald"
    assert node_token(0, "ff", 0, "/", "proposald") == "@ros2_lv/0/ff/0/0/NN/%/%/proposald"
    tok = endpoint_token(
        "MP",
        7,
        "abc123",
        3,
        4,
        "/auv",
        "proposald",
        "/sonar/proposals",
        "vision_msgs/msg/Detection2DArray",
        DET_HASH,
        Qos(),
    )
    assert tok == (
        "@ros2_lv/7/abc123/3/4/MP/%/%auv/proposald/%sonar%proposals/vision_msgs::msg::dds_::Detection2DArray_/"
        + DET_HASH
        + "/::,10:,:,:,,"
    )
    tok = endpoint_token(
        "MS",
        0,
        "ff",
        0,
        1,
        "/",
        "proposald",
        "/sonar/image",
        "sensor_msgs/msg/Image",
        IMAGE_HASH,
        Qos(reliability=BEST_EFFORT, depth=5),
    )
    assert tok == (
        "@ros2_lv/0/ff/0/1/MS/%/%/proposald/%sonar%image/sensor_msgs::msg::dds_::Image_/"
        + IMAGE_HASH
        + "/2::,5:,:,:,,"
    )
    with pytest.raises(ConfigError, match="'MP' or 'MS'"):
        endpoint_token("SS", 0, "ff", 0, 1, "/", "n", "/t", "std_msgs/msg/String", STRING_HASH, Qos())


def test_talker_token_reproduced():
    """The publisher token of a real Jazzy talker (RMW_ZENOH.md), rebuilt from its parts."""
    captured = (
        "@ros2_lv/87/78cf7f7f723020cd89f943acf3eb2710/0/11/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,"
    )
    rebuilt = endpoint_token(
        "MP",
        87,
        "78cf7f7f723020cd89f943acf3eb2710",
        0,
        11,
        "/",
        "talker",
        "/chatter",
        "std_msgs/msg/String",
        STRING_HASH,
        Qos(depth=7),
    )
    assert rebuilt == captured
