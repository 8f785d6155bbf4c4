"""ROS bags as sonar frames: ROS 1 ``.bag`` files and ROS 2 bags (the bag folder ``ros2 bag record``
writes, with sqlite3 or mcap storage, or one ``.db3`` / ``.mcap`` storage file on its own).

One topic at a time, in the bag's order, as :class:`BagFrame` (index, stamp_ns, image, geometry):

- ``sensor_msgs/msg/Image`` (``mono8`` / ``8UC1``, ``mono16`` / ``16UC1``, ``32FC1``): the image in
  its own dtype and scale (uint8, uint16, float32), no geometry;
- ``marine_acoustic_msgs/msg/ProjectedSonarImage``: the polar samples turned into a fan image by
  :func:`.projected.projected_fan` (the same conversion as ARIS recordings), with its FanGeometry.

``stamp_ns`` is the message's header stamp, or the bag's receive time where the header stamp is zero.
Messages are read with rosbags' ``AnyReader`` (the bag's own stored definitions; the shipped ones of
runtime/ros2/msgtypes.py for a bag that stores none) and converted by runtime/ros2/messages.py.
``rosbags`` is an extra (``ros2``) imported on first use; without it opening a bag is a one-line
SourceError saying so. Every problem is a one-line :class:`SourceError` naming the bag: no such topic
(the available ones listed with their types), a type that is not an image, an unsupported encoding,
a corrupt message (its index), a corrupt file (whatever rosbags' parsers raise on it: a changed byte
or a truncation can make them fail with any exception type); the good messages before a bad one are
yielded first. A compressed bag (rosbag2 ``compression_mode`` file or message, compressed mcap or ROS 1
chunks) is decompressed by rosbags whole, by file, message or chunk, as large as its content: it is
read as the user's own recording, not as untrusted input.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...protocol import FanGeometry
from ..errors import SourceError, first_line
from ..ros2.messages import image_from_msg, sonar_image_from_msg
from ..ros2.msgtypes import IMAGE, PROJECTED_SONAR_IMAGE, typestore
from .projected import projected_fan

__all__ = ["SUPPORTED_TYPES", "INSTALL_HINT", "BagFrame", "RawMessage", "Bag", "open_bag", "bag_stem"]

SUPPORTED_TYPES = (IMAGE, PROJECTED_SONAR_IMAGE)
"""Message types a topic may have."""

INSTALL_HINT = "reading bags needs rosbags: install the ros2 extra (pip install 'sonar-proposals[ros2]')"


@dataclass(frozen=True, eq=False)
class BagFrame:
    """One message of the topic: its 0-based index in the topic, capture time, image and geometry."""

    index: int
    stamp_ns: int
    image: np.ndarray
    geometry: FanGeometry | None


@dataclass(frozen=True, eq=False)
class RawMessage:
    """One undecoded message of a topic (:meth:`Bag.raw_messages`), for :meth:`Bag.decode`."""

    topic: str
    msgtype: str
    index: int
    conn: Any
    received_ns: int
    raw: bytes


def bag_stem(path: str | Path) -> str:
    """The name frames of a bag are named after: a folder's name, a file's stem."""
    p = Path(path)
    return p.name if p.is_dir() else p.stem


def _corrupt(exc: BaseException) -> str:
    """What a parser's unexpected exception on a corrupt file says, in one line, with its type (a
    MemoryError: a size field far beyond the file)."""
    if isinstance(exc, MemoryError):
        return "a size beyond memory (corrupt size field)"
    name, text = type(exc).__name__, first_line(exc)
    return f"corrupt file ({name if text == name else f'{name}: {text}'})"


class Bag:
    """An open bag; use as a context manager. ``topics`` maps each topic to its message type."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            from rosbags.highlevel import AnyReader, AnyReaderError
            from rosbags.rosbag1 import ReaderError as Reader1Error
            from rosbags.rosbag2 import ReaderError as Reader2Error
        except ImportError:
            raise SourceError(f"{self.path}: {INSTALL_HINT}") from None
        self._errors: tuple[type[BaseException], ...] = (AnyReaderError, Reader1Error, Reader2Error)
        if not self.path.exists():
            raise SourceError(f"{self.path}: no such bag file or folder")
        store = typestore()  # ours: outside the try, which takes any exception for a corrupt bag
        try:
            self._reader: Any = AnyReader([self.path], default_typestore=store)
            self._reader.open()
        except FileNotFoundError:
            raise SourceError(f"{self.path}: not a bag (no metadata.yaml in the folder)") from None
        except self._errors as exc:
            raise SourceError(f"{self.path}: not a readable bag: {first_line(exc)}") from None
        except OSError as exc:
            raise SourceError(f"{self.path}: cannot read: {exc.strerror or exc}") from None
        except Exception as exc:  # noqa: BLE001 - rosbags' parsers fail on corrupt files in many ways
            raise SourceError(f"{self.path}: not a readable bag: {_corrupt(exc)}") from None
        types: dict[str, set[str]] = {}
        for c in self._reader.connections:
            if not (isinstance(c.topic, str) and c.topic and isinstance(c.msgtype, str) and c.msgtype):
                self._reader.close()
                raise SourceError(f"{self.path}: not a readable bag: a connection without a topic or type")
            types.setdefault(c.topic, set()).add(c.msgtype)
        self.topics: dict[str, str] = {t: " | ".join(sorted(m)) for t, m in sorted(types.items())}

    def check_topic(self, topic: str) -> str:
        """The message type of ``topic``; SourceError if the bag has no such topic or it is not an image."""
        msgtype = self.topics.get(topic)
        if msgtype is None:
            have = ", ".join(f"{t} ({m})" for t, m in self.topics.items()) or "no topics"
            raise SourceError(f"{self.path}: no topic {topic!r}; the bag has {have}")
        if msgtype not in SUPPORTED_TYPES:
            raise SourceError(
                f"{self.path}: topic {topic} has type {msgtype}, not one of {', '.join(SUPPORTED_TYPES)}"
            )
        return msgtype

    def message_count(self, topic: str) -> int:
        """How many messages of ``topic`` the bag's index or metadata lists."""
        self.check_topic(topic)
        return sum(int(c.msgcount) for c in self._reader.connections if c.topic == topic)

    def frames(self, topic: str, start: int = 0) -> Iterator[BagFrame]:
        """The messages of ``topic`` as frames, in the bag's order, from message ``start`` on (the
        ones before it are read but not decoded); SourceError as described above."""
        for item in self.raw_messages(topic, start):
            yield self.decode(item)

    def raw_messages(self, topic: str, start: int = 0) -> Iterator[RawMessage]:
        """The undecoded messages of ``topic`` from message ``start`` on; SourceError naming the
        message where the file itself cannot be read (nothing after it can be)."""
        msgtype = self.check_topic(topic)
        conns = [c for c in self._reader.connections if c.topic == topic]
        index = 0
        messages = self._reader.messages(connections=conns)
        while True:
            try:
                item = next(messages, None)
            except self._errors as exc:
                raise SourceError(
                    f"{self.path}: {topic} message {index}: cannot read: {first_line(exc)}"
                ) from None
            except Exception as exc:  # noqa: BLE001 - a corrupt file, as at open
                raise SourceError(
                    f"{self.path}: {topic} message {index}: cannot read: {_corrupt(exc)}"
                ) from None
            if item is None:
                return
            if index >= start:
                conn, received_ns, raw = item
                yield RawMessage(topic, msgtype, index, conn, int(received_ns), raw)
            index += 1

    def decode(self, m: RawMessage) -> BagFrame:
        """A raw message as a frame; SourceError naming it when it cannot be decoded (the messages
        after it can still be read)."""
        where = f"{self.path}: {m.topic} message {m.index}"
        try:
            msg = self._reader.deserialize(m.raw, m.conn.msgtype)
        except self._errors as exc:
            raise SourceError(f"{where}: corrupt {m.msgtype}: {first_line(exc)}") from None
        except Exception as exc:  # noqa: BLE001 - bytes the stored definition cannot decode
            raise SourceError(f"{where}: corrupt {m.msgtype}: {_corrupt(exc)}") from None
        return _frame(msg, m.msgtype, m.index, m.received_ns, where)

    def close(self) -> None:
        self._reader.close()

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _frame(msg: Any, msgtype: str, index: int, received_ns: int, where: str) -> BagFrame:
    try:
        if msgtype == IMAGE:
            ros = image_from_msg(msg)
            image, geometry, header = ros.image, None, ros.header
        else:
            polar = sonar_image_from_msg(msg)
            image, geometry = projected_fan(polar.samples, polar.beam_directions, polar.ranges)
            header = polar.header
    except SourceError as exc:
        raise SourceError(f"{where}: {exc}") from None
    except AttributeError as exc:  # the bag's own definition of the type lacks a field
        raise SourceError(f"{where}: not a usable {msgtype}: {exc}") from None
    stamp = header.stamp_ns
    return BagFrame(index, stamp if stamp > 0 else received_ns, image, geometry)


def open_bag(path: str | Path) -> Bag:
    """Open a ROS 1 ``.bag``, a ROS 2 bag folder, or a ``.db3`` / ``.mcap`` file (SourceError if not one)."""
    return Bag(path)
