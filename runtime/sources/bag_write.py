"""Writing sonar messages to ROS bags, and ARIS recordings as ProjectedSonarImage messages.

:func:`write_bag` writes CDR payloads (from runtime/ros2/messages.py ``encode_image`` /
``encode_sonar_image``) of one topic to a ROS 2 bag folder (``storage`` ``"sqlite3"`` or ``"mcap"``,
as ``ros2 bag record`` writes it: ``metadata.yaml`` and one storage file) or a ROS 1 ``.bag`` file
(``"ros1"``: the payloads converted to ROS 1 serialization, ``std_msgs/Header`` with its ``seq``,
the message definitions of ROS 1 Noetic plus the shipped ones). :func:`aris_sonar_messages` gives
the frames of an ``.aris`` recording as ProjectedSonarImage payloads: the samples in natural beam
order, one unit vector ``(0, sin b, cos b)`` per beam bearing ``b`` (x up, y starboard, z forward,
see :mod:`.projected`) and the centre of each range cell. Both need ``rosbags`` (the ``ros2`` extra).
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SourceError
from ..ros2.messages import Header, encode_sonar_image
from ..ros2.msgtypes import shipped_definitions, typestore
from .aris import aris_bearings_deg, open_aris
from .bag import INSTALL_HINT

__all__ = ["STORAGES", "write_bag", "aris_sonar_messages", "beam_directions"]

STORAGES = ("sqlite3", "mcap", "ros1")


@functools.lru_cache(maxsize=1)
def _ros1_typestore() -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    types: dict[str, Any] = {}
    for name, text in shipped_definitions().items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def write_bag(
    path: str | Path, topic: str, msgtype: str, messages: Iterable[tuple[int, bytes]], storage: str
) -> int:
    """Write ``(receive time ns, CDR payload)`` pairs of ``msgtype`` on ``topic``; returns how many.

    ``path`` must not exist (a ROS 2 bag is a new folder, a ROS 1 bag a new file).
    """
    if storage not in STORAGES:
        raise SourceError(f"{path}: unknown bag storage {storage!r} (one of {', '.join(STORAGES)})")
    try:
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin, Writer
    except ImportError:
        raise SourceError(f"{path}: {INSTALL_HINT}") from None
    ts = typestore()
    n = 0
    if storage == "ros1":
        store1 = _ros1_typestore()
        with Writer1(Path(path)) as w1:
            conn = w1.add_connection(topic, msgtype, typestore=store1)
            for stamp, payload in messages:
                w1.write(conn, stamp, ts.cdr_to_ros1(payload, msgtype))
                n += 1
        return n
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(Path(path), version=Writer.VERSION_LATEST, storage_plugin=plugin) as w2:
        conn = w2.add_connection(topic, msgtype, typestore=ts)
        for stamp, payload in messages:
            w2.write(conn, stamp, payload)
            n += 1
    return n


def beam_directions(bearings_deg: Any) -> np.ndarray:
    """Unit vectors ``(n, 3)`` (x up, y starboard, z forward) of beams at ``bearings_deg`` (positive
    to starboard, elevation 0): ``(0, sin b, cos b)``."""
    b = np.radians(np.asarray(bearings_deg, dtype=np.float64).reshape(-1))
    return np.stack([np.zeros_like(b), np.sin(b), np.cos(b)], axis=1)


def aris_sonar_messages(path: str | Path, frame_id: str = "sonar") -> Iterator[tuple[int, bytes]]:
    """``(capture time ns, ProjectedSonarImage CDR payload)`` of each frame of an ``.aris`` recording
    (SourceError, after the good frames, at a truncated or corrupt one)."""
    with open_aris(path) as f:
        for frame in f:
            h = frame.header
            dirs = beam_directions(aris_bearings_deg(h))
            centres = frame.ranges + 0.5 * h.sample_length
            payload = encode_sonar_image(
                frame.samples,
                dirs,
                centres,
                Header.from_ns(frame.stamp_ns, frame_id),
                sound_speed=float(h.sound_speed),
            )
            yield frame.stamp_ns, payload
