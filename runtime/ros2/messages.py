"""Sonar images from ROS 2 CDR payloads (and back): ``sensor_msgs/msg/Image`` and ProjectedSonarImage.

- :func:`decode_image`: ``sensor_msgs/msg/Image`` with encoding ``mono8`` / ``8UC1`` (uint8),
  ``mono16`` / ``16UC1`` (uint16) or ``32FC1`` (float32) -> :class:`RosImage` (a (height, width)
  array in native byte order, the header). ``step`` may pad rows; ``is_bigendian`` is honoured.
- :func:`decode_sonar_image`: ``marine_acoustic_msgs/msg/ProjectedSonarImage`` -> :class:`PolarImage`:
  the samples as a (n_ranges, n_beams) array (SonarImageData is row-major with the beam index varying
  fastest: sample ``(r, b)`` is element ``r * beam_count + b``), the beam directions (n_beams, 3),
  the range of each row in metres, sound speed and frequency.
- :func:`image_from_msg`, :func:`sonar_image_from_msg`: the same for a message already deserialized
  (by rosbags' AnyReader from a bag, CDR or ROS 1 serialization).
- :func:`encode_image`, :func:`encode_sonar_image`: the reverse (replay tools and tests).

Sizes are checked before any array is built (width x height x bytes per pixel against ``step`` and
the data length, the polar data length against ``len(ranges) * beam_count * itemsize``), and before
rosbags decodes a payload: at most ``MAX_LINK_BYTES`` bytes (what the service's Zenoh sessions
receive), and a ProjectedSonarImage at most :data:`MAX_BEAMS` beam directions (rosbags builds a
Python object for each: 2 million beams in 50 MB took 0.66 GB; a bag's messages, which rosbags decodes
itself, are held to MAX_BEAMS after decoding); every
problem is a one-line :class:`~sonar_proposals.runtime.errors.SourceError` naming the message type.
CDR is read and written by ``rosbags`` (imported on first use, through :func:`.msgtypes.typestore`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ...protocol import MAX_HEIGHT, MAX_LINK_BYTES, MAX_PIXELS, MAX_WIDTH
from ..errors import ImageError, SourceError
from .msgtypes import IMAGE, PROJECTED_SONAR_IMAGE, typestore

__all__ = [
    "IMAGE_ENCODINGS",
    "SONAR_DTYPES",
    "Header",
    "RosImage",
    "PolarImage",
    "deserialize",
    "serialize",
    "ros_header",
    "decode_image",
    "decode_sonar_image",
    "beam_directions_count",
    "MAX_BEAMS",
    "image_from_msg",
    "sonar_image_from_msg",
    "encode_image",
    "encode_sonar_image",
]

IMAGE_ENCODINGS: dict[str, np.dtype] = {
    "mono8": np.dtype(np.uint8),
    "8UC1": np.dtype(np.uint8),
    "mono16": np.dtype(np.uint16),
    "16UC1": np.dtype(np.uint16),
    "32FC1": np.dtype(np.float32),
}
"""sensor_msgs/msg/Image encodings accepted, and the array dtype of each."""

_ENCODING_OF: dict[np.dtype, str] = {
    np.dtype(np.uint8): "mono8",
    np.dtype(np.uint16): "mono16",
    np.dtype(np.float32): "32FC1",
}

SONAR_DTYPES = tuple(
    np.dtype(t)
    for t in (np.uint8, np.int8, np.uint16, np.int16, np.uint32, np.int32, np.uint64, np.int64, np.float32)
) + (np.dtype(np.float64),)
"""SonarImageData ``dtype`` codes 0..9 (DTYPE_UINT8 .. DTYPE_FLOAT64) as numpy dtypes."""


@dataclass(frozen=True)
class Header:
    """A ``std_msgs/msg/Header``: stamp (``sec``, ``nanosec``) and ``frame_id``."""

    sec: int
    nanosec: int
    frame_id: str

    @property
    def stamp_ns(self) -> int:
        return self.sec * 1_000_000_000 + self.nanosec

    @classmethod
    def from_ns(cls, stamp_ns: int, frame_id: str) -> Header:
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        return cls(sec, nanosec, frame_id)


@dataclass(frozen=True, eq=False)
class RosImage:
    """A decoded sensor_msgs/msg/Image: ``image`` (height, width) uint8, uint16 or float32, and its header."""

    header: Header
    image: np.ndarray
    encoding: str


@dataclass(frozen=True, eq=False)
class PolarImage:
    """A decoded ProjectedSonarImage: ``samples`` (n_ranges, n_beams), ``beam_directions`` float64
    (n_beams, 3) unit vectors (z forward, x up), ``ranges`` float32 (n_ranges,) metres."""

    header: Header
    samples: np.ndarray
    beam_directions: np.ndarray
    ranges: np.ndarray
    sound_speed: float
    frequency: float


MAX_BEAMS = MAX_WIDTH
"""Most beam directions a ProjectedSonarImage may have (its fan is at most MAX_WIDTH pixels wide)."""


def deserialize(payload: bytes | bytearray | memoryview, typename: str) -> Any:
    """A rosbags message from CDR bytes (with the 4-byte encapsulation header); SourceError if malformed
    or larger than ``MAX_LINK_BYTES``."""
    from rosbags.serde import SerdeError

    size = memoryview(payload).nbytes
    if size > MAX_LINK_BYTES:
        raise SourceError(f"{typename}: {size} bytes, above the {MAX_LINK_BYTES} a message may have")
    try:
        return typestore().deserialize_cdr(payload, typename)
    except SerdeError as exc:
        reason = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise SourceError(
            f"{typename}: truncated or malformed CDR ({len(payload)} bytes): {reason}"
        ) from None


def serialize(msg: Any, typename: str) -> bytes:
    """CDR bytes (little-endian, with the encapsulation header ``00 01 00 00``) of a rosbags message."""
    return bytes(typestore().serialize_cdr(msg, typename))


def _header(msg: Any) -> Header:
    return Header(int(msg.stamp.sec), int(msg.stamp.nanosec), str(msg.frame_id))


def ros_header(header: Header) -> Any:
    """The rosbags ``std_msgs/msg/Header`` of ``header``."""
    types = typestore().types
    stamp = types["builtin_interfaces/msg/Time"](sec=header.sec, nanosec=header.nanosec)
    return types["std_msgs/msg/Header"](stamp=stamp, frame_id=header.frame_id)


def _bytes_view(data: Any) -> np.ndarray:
    return np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.view(np.uint8)


def decode_image(payload: bytes | bytearray | memoryview) -> RosImage:
    """A sensor_msgs/msg/Image CDR payload as a native-byte-order (height, width) array and its header."""
    return image_from_msg(deserialize(payload, IMAGE))


def image_from_msg(msg: Any) -> RosImage:
    """:func:`decode_image` of an already deserialized sensor_msgs/msg/Image (CDR or a ROS 1 bag)."""
    enc = str(msg.encoding)
    dtype = IMAGE_ENCODINGS.get(enc)
    if dtype is None:
        raise SourceError(f"{IMAGE}: unsupported encoding {enc!r} (supported: {', '.join(IMAGE_ENCODINGS)})")
    h, w, step, big = int(msg.height), int(msg.width), int(msg.step), int(msg.is_bigendian)
    if not (1 <= w <= MAX_WIDTH and 1 <= h <= MAX_HEIGHT) or w * h > MAX_PIXELS:
        raise SourceError(
            f"{IMAGE}: size {w}x{h} outside 1x1..{MAX_WIDTH}x{MAX_HEIGHT} or above {MAX_PIXELS} pixels"
        )
    if big not in (0, 1):
        raise SourceError(f"{IMAGE}: is_bigendian must be 0 or 1, got {big}")
    row = w * dtype.itemsize
    if step < row:
        raise SourceError(f"{IMAGE}: step {step} < width {w} x {dtype.itemsize} bytes per pixel")
    data = _bytes_view(msg.data)
    if data.size != step * h:
        raise SourceError(
            f"{IMAGE}: data has {data.size} bytes, expected step {step} x height {h} = {step * h}"
        )
    wire = dtype.newbyteorder(">" if big else "<")
    image = np.ndarray((h, w), dtype=wire, buffer=data, strides=(step, dtype.itemsize))
    if wire != dtype or step != row:
        image = np.ascontiguousarray(image, dtype=dtype)
    return RosImage(_header(msg.header), image, enc)


def decode_sonar_image(payload: bytes | bytearray | memoryview) -> PolarImage:
    """A marine_acoustic_msgs/msg/ProjectedSonarImage CDR payload as polar samples, beams and ranges."""
    beams = beam_directions_count(payload)
    if beams is not None and beams > MAX_BEAMS:
        raise SourceError(f"{PROJECTED_SONAR_IMAGE}: {beams} beam directions, above {MAX_BEAMS}")
    return sonar_image_from_msg(deserialize(payload, PROJECTED_SONAR_IMAGE))


def beam_directions_count(payload: bytes | bytearray | memoryview) -> int | None:
    """The length of a ProjectedSonarImage CDR payload's ``beam_directions``, read without decoding the
    message (the fields before it: Header ``stamp`` 8 bytes and ``frame_id`` string, PingInfo two
    float32 and two float32 sequences; CDR aligns each field to its size, counted after the 4-byte
    encapsulation header); None where the payload ends first or is not plain CDR (rosbags then says
    what is wrong)."""
    b = memoryview(payload).cast("B")
    if len(b) < 4 or b[0] != 0 or b[1] not in (0, 1):
        return None
    little = b[1] == 1
    pos = 8  # stamp: int32 sec, uint32 nanosec

    def u32() -> int | None:
        nonlocal pos
        pos = (pos + 3) // 4 * 4
        if 4 + pos + 4 > len(b):
            return None
        v = int.from_bytes(b[4 + pos : 4 + pos + 4], "little" if little else "big")
        pos += 4
        return v

    for skip in (1, None, 4, 4):  # frame_id (bytes), frequency + sound_speed, tx and rx beamwidths
        if skip is None:
            pos = (pos + 3) // 4 * 4 + 8
            continue
        n = u32()
        if n is None:
            return None
        pos += n * skip
    return u32()


def sonar_image_from_msg(msg: Any) -> PolarImage:
    """:func:`decode_sonar_image` of an already deserialized ProjectedSonarImage (CDR or a ROS 1 bag)."""
    img = msg.image
    code, beams, big = int(img.dtype), int(img.beam_count), bool(img.is_bigendian)
    if not 0 <= code < len(SONAR_DTYPES):
        raise SourceError(f"{PROJECTED_SONAR_IMAGE}: unknown image dtype {code} (0..{len(SONAR_DTYPES) - 1})")
    dtype = SONAR_DTYPES[code]
    n_dirs = len(msg.beam_directions)
    ranges = np.asarray(msg.ranges, dtype=np.float32)
    n_ranges = int(ranges.shape[0])
    if n_dirs > MAX_BEAMS:
        raise SourceError(f"{PROJECTED_SONAR_IMAGE}: {n_dirs} beam directions, above {MAX_BEAMS}")
    if beams < 1 or n_dirs != beams:
        raise SourceError(
            f"{PROJECTED_SONAR_IMAGE}: beam_count {beams} must be >= 1 and equal len(beam_directions) {n_dirs}"
        )
    if n_ranges < 1 or beams * n_ranges > MAX_PIXELS:
        raise SourceError(
            f"{PROJECTED_SONAR_IMAGE}: {n_ranges} ranges x {beams} beams outside 1..{MAX_PIXELS} samples"
        )
    data = _bytes_view(img.data)
    expected = n_ranges * beams * dtype.itemsize
    if data.size != expected:
        raise SourceError(
            f"{PROJECTED_SONAR_IMAGE}: image data has {data.size} bytes, expected {n_ranges} ranges x "
            f"{beams} beams x {dtype.itemsize} = {expected}"
        )
    wire = dtype.newbyteorder(">" if big else "<")
    samples = np.frombuffer(data, dtype=wire).reshape(n_ranges, beams)
    if wire != dtype:
        samples = samples.astype(dtype)
    dirs = np.array([(v.x, v.y, v.z) for v in msg.beam_directions], dtype=np.float64).reshape(beams, 3)
    ping = msg.ping_info
    return PolarImage(
        _header(msg.header), samples, dirs, ranges, float(ping.sound_speed), float(ping.frequency)
    )


def encode_image(image: np.ndarray, header: Header, encoding: str | None = None) -> bytes:
    """A sensor_msgs/msg/Image CDR payload of a 2-D uint8, uint16 or float32 array (little-endian, no padding)."""
    a = np.asarray(image)
    enc = _ENCODING_OF.get(a.dtype) if encoding is None else encoding
    if a.ndim != 2 or enc not in IMAGE_ENCODINGS or IMAGE_ENCODINGS[enc] != a.dtype:
        raise ImageError(f"{IMAGE}: cannot encode a {a.dtype} array of shape {a.shape} as {enc!r}")
    a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
    h, w = a.shape
    msg = typestore().types[IMAGE](
        header=ros_header(header),
        height=h,
        width=w,
        encoding=enc,
        is_bigendian=0,
        step=w * a.dtype.itemsize,
        data=a.reshape(-1).view(np.uint8),
    )
    return serialize(msg, IMAGE)


def encode_sonar_image(
    samples: np.ndarray,
    beam_directions: np.ndarray,
    ranges: np.ndarray,
    header: Header,
    sound_speed: float = 0.0,
    frequency: float = 0.0,
) -> bytes:
    """A ProjectedSonarImage CDR payload of (n_ranges, n_beams) ``samples`` (little-endian)."""
    s = np.asarray(samples)
    dirs = np.asarray(beam_directions, dtype=np.float64)
    rng = np.asarray(ranges, dtype=np.float32)
    if (
        s.ndim != 2
        or s.dtype not in SONAR_DTYPES
        or dirs.shape != (s.shape[1], 3)
        or rng.shape != (s.shape[0],)
    ):
        raise ImageError(
            f"{PROJECTED_SONAR_IMAGE}: cannot encode samples {s.dtype} {s.shape} with beam_directions "
            f"{dirs.shape} and ranges {rng.shape}"
        )
    types = typestore().types
    vec = types["geometry_msgs/msg/Vector3"]
    data = np.ascontiguousarray(s, dtype=s.dtype.newbyteorder("<")).reshape(-1).view(np.uint8)
    msg = types[PROJECTED_SONAR_IMAGE](
        header=ros_header(header),
        ping_info=types["marine_acoustic_msgs/msg/PingInfo"](
            frequency=frequency,
            sound_speed=sound_speed,
            tx_beamwidths=np.zeros(0, np.float32),
            rx_beamwidths=np.zeros(0, np.float32),
        ),
        beam_directions=[vec(x=float(x), y=float(y), z=float(z)) for x, y, z in dirs],
        ranges=rng,
        image=types["marine_acoustic_msgs/msg/SonarImageData"](
            is_bigendian=False, dtype=SONAR_DTYPES.index(s.dtype), beam_count=s.shape[1], data=data
        ),
    )
    return serialize(msg, PROJECTED_SONAR_IMAGE)
