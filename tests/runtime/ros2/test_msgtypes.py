"""RIHS01 constants against rosbags' own hash of the shipped definitions (and RMW_ZENOH.md's values)."""

from __future__ import annotations

from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from sonar_proposals.runtime.ros2 import msgtypes

MSG_DIR = Path(msgtypes.__file__).with_name("msg")


def _fresh_store():
    """A typestore built here from the .msg files on disk, independently of msgtypes.typestore()."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(MSG_DIR.glob("*/*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{path.parent.name}/msg/{path.stem}"))
    store.register(types)
    return store


def test_constants_equal_rosbags_hashes_of_shipped_definitions():
    store = _fresh_store()
    for typename, constant in msgtypes.TYPE_HASHES.items():
        assert store.hash_rihs01(typename) == constant, typename
    assert (
        msgtypes.typestore().hash_rihs01(msgtypes.DETECTION2D_ARRAY)
        == msgtypes.TYPE_HASHES[msgtypes.DETECTION2D_ARRAY]
    )


def test_constants_equal_the_documented_values():
    """The values of RMW_ZENOH.md (std_msgs/String also equals rmw_zenoh's design.md)."""
    assert msgtypes.TYPE_HASHES == {
        "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
        "sensor_msgs/msg/Image": "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
        "vision_msgs/msg/Detection2DArray": "RIHS01_214274120007f4a683866481336b70310268cfa107aebe9d594a6acf75bda968",
        "marine_acoustic_msgs/msg/ProjectedSonarImage": "RIHS01_e9d0b934ee8332c9f79e04c361de0793c165b2dee14f2c0d25c3227cd50d46f1",
    }


def test_shipped_definitions_and_licences():
    defs = msgtypes.shipped_definitions()
    assert set(defs) == {
        "vision_msgs/msg/BoundingBox2D",
        "vision_msgs/msg/Detection2D",
        "vision_msgs/msg/Detection2DArray",
        "vision_msgs/msg/ObjectHypothesis",
        "vision_msgs/msg/ObjectHypothesisWithPose",
        "vision_msgs/msg/Point2D",
        "vision_msgs/msg/Pose2D",
        "marine_acoustic_msgs/msg/PingInfo",
        "marine_acoustic_msgs/msg/ProjectedSonarImage",
        "marine_acoustic_msgs/msg/SonarImageData",
    }
    assert (
        "vision_msgs/Pose2D center" in defs["vision_msgs/msg/BoundingBox2D"]
    )  # 4.x, not geometry_msgs/Pose2D
    assert "Apache License" in (MSG_DIR / "vision_msgs" / "LICENSE").read_text()
    assert "BSD 3-Clause License" in (MSG_DIR / "marine_acoustic_msgs" / "LICENSE").read_text()
