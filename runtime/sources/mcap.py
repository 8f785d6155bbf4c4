"""Frames of an MCAP recording made by ``sonar-view --record`` (``sonar-detect --mcap``, ``sonar-replay --mcap``).

The image channel (``/<prefix>/<sonar>/image``, ``foxglove.RawImage`` in protobuf: mono8, mono16,
32FC1) gives the pixels and the stamp; the ``.../geometry`` channel beside it (JSON, logged just
before each image with the same stamp) the fan geometry. ``topic`` picks the image channel; without
it the recording must hold one. RawImage is decoded here (a few protobuf fields, by number: the
vehicle install has no protobuf); the ``mcap`` package reads the file, imported only when a
recording is opened (one line naming the ``view`` extra when it is missing).

The frames are read with the stream reader, so a recording cut by a crash gives every frame up to its
last finished chunk, then one fatal error line (its topics are then found by a first pass over it;
a whole file's are in its summary). Frames are named ``<file stem>#<index>`` (the
index among the chosen channel's messages).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ...protocol import MAX_HEIGHT, MAX_PIXELS, MAX_WIDTH, FanGeometry
from ..errors import SourceError, first_line
from .frames import FrameSource, SourceFrame

IMAGE_SCHEMA = "foxglove.RawImage"
_U8, _U16, _F32 = np.dtype("u1"), np.dtype("<u2"), np.dtype("<f4")
DTYPES: dict[str, np.dtype] = {"mono8": _U8, "8UC1": _U8, "mono16": _U16, "16UC1": _U16, "32FC1": _F32}
# foxglove.RawImage field numbers (foxglove's RawImage.proto)
F_TIMESTAMP, F_WIDTH, F_HEIGHT, F_ENCODING, F_STEP, F_DATA = 1, 2, 3, 4, 5, 6


def _mcap() -> Any:
    try:
        from mcap import stream_reader
    except ImportError:
        raise SourceError(
            "reading MCAP needs the mcap package: pip install 'sonar-proposals[mcap]'"
        ) from None
    return stream_reader


def _varint(buf: memoryview, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if pos >= len(buf) or shift > 63:
            raise SourceError("truncated protobuf varint")
        b = buf[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, pos
        shift += 7


def proto_fields(data: bytes | memoryview) -> dict[int, Any]:
    """The fields of one protobuf message by number (the last occurrence wins): ints, or memoryviews
    for length-delimited fields. Raises SourceError on a malformed message."""
    buf, pos = memoryview(data), 0
    out: dict[int, Any] = {}
    while pos < len(buf):
        key, pos = _varint(buf, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            out[number], pos = _varint(buf, pos)
        elif wire == 1:
            if pos + 8 > len(buf):
                raise SourceError("truncated protobuf fixed64")
            out[number], pos = struct.unpack_from("<Q", buf, pos)[0], pos + 8
        elif wire == 5:
            if pos + 4 > len(buf):
                raise SourceError("truncated protobuf fixed32")
            out[number], pos = struct.unpack_from("<I", buf, pos)[0], pos + 4
        elif wire == 2:
            n, pos = _varint(buf, pos)
            if pos + n > len(buf):
                raise SourceError("truncated protobuf field")
            out[number], pos = buf[pos : pos + n], pos + n
        else:
            raise SourceError(f"protobuf wire type {wire} not supported")
    return out


def decode_raw_image(data: bytes | memoryview) -> tuple[np.ndarray, int]:
    """A ``foxglove.RawImage`` message as (image, stamp_ns). SourceError where it is not a frame."""
    f = proto_fields(data)
    width, height = int(f.get(F_WIDTH, 0)), int(f.get(F_HEIGHT, 0))
    encoding = bytes(f.get(F_ENCODING, b"")).decode("utf-8", "replace")
    dtype = DTYPES.get(encoding)
    if dtype is None:
        raise SourceError(f"image encoding {encoding!r} is not one of {', '.join(DTYPES)}")
    if not (0 < width <= MAX_WIDTH and 0 < height <= MAX_HEIGHT and width * height <= MAX_PIXELS):
        raise SourceError(f"image size {width}x{height} outside the protocol's limits")
    step = int(f.get(F_STEP, width * dtype.itemsize))
    pixels = f.get(F_DATA, memoryview(b""))
    if step < width * dtype.itemsize or len(pixels) < step * height:
        raise SourceError(f"image data of {len(pixels)} bytes too short for {width}x{height} {encoding}")
    rows = np.frombuffer(pixels, np.uint8, step * height).reshape(height, step)
    image = rows[:, : width * dtype.itemsize].copy().view(dtype).reshape(height, width)
    ts = proto_fields(f.get(F_TIMESTAMP, b""))
    stamp = int(ts.get(1, 0)) * 1_000_000_000 + int(ts.get(2, 0))
    return image.astype(dtype.newbyteorder("="), copy=False), stamp


def _geometry(data: bytes) -> tuple[int | None, FanGeometry | None]:
    try:
        rec = json.loads(data)
        g = rec.get("geometry")
        if g is None:
            return int(rec["stamp_ns"]), None
        values = (g["apex_x"], g["apex_y"], g["metres_per_pixel"], g["orientation_deg"])
        return int(rec["stamp_ns"]), FanGeometry(*(float(v) for v in values))
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        raise SourceError(f"bad geometry message ({first_line(exc)})") from None


class McapFrames(FrameSource):
    """The frames of one image channel of an MCAP recording (see the module's text)."""

    recorded = True

    def __init__(self, path: str | Path, topic: str | None = None) -> None:
        self.path, self.stem = Path(path), Path(path).stem
        _mcap()  # the one-line error where the extra is missing, before anything else
        topics = self._image_topics()
        if topic is None:
            if len(topics) != 1:
                found = ", ".join(topics) or "none"
                raise SourceError(f"{self.path}: choose the image topic with --topic (image topics: {found})")
            topic = topics[0]
        elif topic not in topics:
            raise SourceError(f"{self.path}: no {IMAGE_SCHEMA} topic {topic!r} (found: {', '.join(topics)})")
        self.topic = topic
        self.geometry_topic = topic.rsplit("/", 1)[0] + "/geometry"

    def _records(self) -> Iterator[Any]:
        stream_reader = _mcap()
        try:
            with open(self.path, "rb") as f:
                yield from stream_reader.StreamReader(f, skip_magic=False).records
        except OSError as exc:
            raise SourceError(f"{self.path}: cannot read ({exc.strerror or exc})") from None
        except SourceError:
            raise
        except Exception as exc:  # noqa: BLE001 - mcap's errors (bad magic, a cut chunk) share no base
            raise SourceError(f"{self.path}: {first_line(exc) or type(exc).__name__}") from None

    def _image_topics(self) -> list[str]:
        """The image topics: from the summary where the file has one, else (a cut file) a whole pass."""
        from mcap.reader import make_reader
        from mcap.records import Channel, Schema

        try:
            with open(self.path, "rb") as f:
                summary = make_reader(f).get_summary()
        except OSError as exc:
            raise SourceError(f"{self.path}: cannot read ({exc.strerror or exc})") from None
        except Exception:  # noqa: BLE001 - no summary to be read (a cut file): the pass below
            summary = None
        if summary is not None:
            names = {i: sc.name for i, sc in summary.schemas.items()}
            chans = sorted(summary.channels.values(), key=lambda c: c.id)
            return [c.topic for c in chans if names.get(c.schema_id) == IMAGE_SCHEMA]
        schemas: dict[int, str] = {}
        topics: list[str] = []
        try:
            for rec in self._records():
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel) and schemas.get(rec.schema_id) == IMAGE_SCHEMA:
                    if rec.topic not in topics:
                        topics.append(rec.topic)
        except SourceError:
            if not topics:
                raise
        return topics

    def __iter__(self) -> Iterator[SourceFrame]:
        from mcap.records import Channel, Message

        channels: dict[int, str] = {}
        geometry: tuple[int | None, FanGeometry | None] = (None, None)
        index = 0
        try:
            for rec in self._records():
                if isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    topic = channels.get(rec.channel_id)
                    if topic == self.geometry_topic:
                        geometry = _geometry(rec.data)
                    elif topic == self.topic:
                        name = f"{self.stem}#{index}"
                        index += 1
                        try:
                            image, stamp = decode_raw_image(rec.data)
                        except SourceError as exc:
                            yield SourceFrame(name, None, error=f"{self.path}: message {index - 1}: {exc}")
                            continue
                        geo = geometry[1] if geometry[0] == stamp else None
                        yield SourceFrame(name, image, geo, stamp)
        except SourceError as exc:
            yield SourceFrame(f"{self.stem}#{index}", None, error=f"{exc} (after {index} frames)", fatal=True)
