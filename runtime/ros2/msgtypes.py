"""The ROS 2 message types the service speaks, their RIHS01 hashes, and a rosbags typestore for them.

std_msgs, builtin_interfaces, geometry_msgs and sensor_msgs come from rosbags' Jazzy typestore;
vision_msgs 4.1.1 (Apache-2.0) and marine_acoustic_msgs 2.1.0 (BSD-3-Clause) are registered from
the ``.msg`` definitions shipped beside this module (``msg/<package>/``, each with its LICENSE).

The hashes are constants, so a running service never computes them; ``tests/runtime/ros2/
test_types.py`` checks them against ``Typestore.hash_rihs01`` of the shipped definitions. A wrong hash
is silent loss on the ROS side (rmw_zenoh drops data whose key carries another hash), never an error.
vision_msgs 3.x has another Detection2DArray hash (its ``BoundingBox2D.center`` was a
``geometry_msgs/Pose2D``): 4.x is the one spoken here. ``rosbags`` is imported on first use.
"""

from __future__ import annotations

import functools
from importlib import resources
from typing import Any

__all__ = [
    "IMAGE",
    "PROJECTED_SONAR_IMAGE",
    "DETECTION2D_ARRAY",
    "STRING",
    "TYPE_HASHES",
    "HUMBLE_HASH",
    "SHIPPED_PACKAGES",
    "shipped_definitions",
    "typestore",
]

IMAGE = "sensor_msgs/msg/Image"
PROJECTED_SONAR_IMAGE = "marine_acoustic_msgs/msg/ProjectedSonarImage"
DETECTION2D_ARRAY = "vision_msgs/msg/Detection2DArray"
STRING = "std_msgs/msg/String"

TYPE_HASHES = {
    STRING: "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    IMAGE: "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
    DETECTION2D_ARRAY: "RIHS01_214274120007f4a683866481336b70310268cfa107aebe9d594a6acf75bda968",
    PROJECTED_SONAR_IMAGE: "RIHS01_e9d0b934ee8332c9f79e04c361de0793c165b2dee14f2c0d25c3227cd50d46f1",
}
"""RIHS01 type hash of each type this package publishes or subscribes to."""

HUMBLE_HASH = "TypeHashNotSupported"
"""What Humble's rmw_zenoh writes in the hash chunk of keys and tokens."""

SHIPPED_PACKAGES = ("vision_msgs", "marine_acoustic_msgs")


def shipped_definitions() -> dict[str, str]:
    """``{'pkg/msg/Name': text of Name.msg}`` for every definition shipped in ``msg/``."""
    root = resources.files(__package__).joinpath("msg")
    out = {}
    for pkg in SHIPPED_PACKAGES:
        for entry in sorted(root.joinpath(pkg).iterdir(), key=lambda e: e.name):
            if entry.name.endswith(".msg"):
                out[f"{pkg}/msg/{entry.name[:-4]}"] = entry.read_text(encoding="utf-8")
    return out


@functools.lru_cache(maxsize=1)
def typestore() -> Any:
    """A rosbags ``Typestore`` (Jazzy) with the shipped definitions registered; built once per process."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for name, text in shipped_definitions().items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store
