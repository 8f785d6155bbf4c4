"""sensor_msgs/msg/Image and ProjectedSonarImage CDR <-> arrays: hand-built CDR, round trips, bad inputs."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from sonar_proposals.protocol import MAX_LINK_BYTES
from sonar_proposals.runtime.errors import ImageError, SourceError
from sonar_proposals.runtime.ros2.messages import (
    MAX_BEAMS,
    Header,
    beam_directions_count,
    decode_image,
    decode_sonar_image,
    encode_image,
    encode_sonar_image,
    ros_header,
    serialize,
    sonar_image_from_msg,
)
from sonar_proposals.runtime.ros2.msgtypes import PROJECTED_SONAR_IMAGE, typestore


class Cdr:
    """A little-endian XCDR1 writer written from the CDR rules (alignment to the primitive's size)."""

    def __init__(self):
        self.body = bytearray()

    def _align(self, n: int) -> None:
        self.body.extend(b"\0" * (-len(self.body) % n))

    def u8(self, v: int) -> Cdr:
        self.body.append(v)
        return self

    def u32(self, v: int) -> Cdr:
        self._align(4)
        self.body.extend(struct.pack("<I", v))
        return self

    def string(self, s: str) -> Cdr:
        raw = s.encode() + b"\0"
        self.u32(len(raw)).body.extend(raw)
        return self

    def octets(self, data: bytes) -> Cdr:
        self.u32(len(data)).body.extend(data)
        return self

    def bytes(self) -> bytes:
        return b"\x00\x01\x00\x00" + bytes(self.body)


def image_cdr(h, w, enc, big, step, data, sec=1, nanosec=2, frame="sonar") -> bytes:
    c = Cdr().u32(sec).u32(nanosec).string(frame).u32(h).u32(w).string(enc).u8(big).u32(step)
    return c.octets(data).bytes()


HEADER = Header(1, 2, "sonar")


def test_mono8_hand_built_both_ways():
    raw = image_cdr(2, 3, "mono8", 0, 3, bytes(range(6)))
    assert raw.hex() == (
        "00010000"
        "01000000"
        "02000000"
        "06000000"
        "736f6e617200"
        "0000"
        "02000000"
        "03000000"
        "06000000"
        "6d6f6e6f3800"
        "00"  # is_bigendian, right after the string (a byte needs no alignment)
        "00"  # padding to 4 for step
        "03000000"
        "06000000"
        "000102030405"
    )  # encapsulation, stamp, frame_id, pad, height, width, encoding, is_bigendian, pad, step, data
    img = decode_image(raw)
    assert img.header == HEADER and img.encoding == "mono8"
    assert img.image.dtype == np.uint8 and img.image.tolist() == [[0, 1, 2], [3, 4, 5]]
    assert encode_image(np.arange(6, dtype=np.uint8).reshape(2, 3), HEADER) == raw


@pytest.mark.parametrize("big", [0, 1])
def test_mono16_byte_orders(big):
    values = [[1, 258], [65535, 0]]
    data = np.array(values, dtype=">u2" if big else "<u2").tobytes()
    img = decode_image(image_cdr(2, 2, "mono16", big, 4, data))
    assert img.image.dtype == np.uint16 and img.image.dtype.isnative and img.image.tolist() == values


@pytest.mark.parametrize("big", [0, 1])
def test_32fc1_byte_orders(big):
    values = [[-1.5, 0.25, 1e6]]
    data = np.array(values, dtype=">f4" if big else "<f4").tobytes()
    img = decode_image(image_cdr(1, 3, "32FC1", big, 12, data, sec=7, nanosec=999_999_999, frame="fls"))
    assert img.image.dtype == np.float32 and img.image.tolist() == values
    assert img.header == Header(7, 999_999_999, "fls") and img.header.stamp_ns == 7_999_999_999


def test_padded_rows():
    img = decode_image(image_cdr(2, 3, "mono8", 0, 4, bytes([0, 1, 2, 99, 3, 4, 5, 99])))
    assert img.image.tolist() == [[0, 1, 2], [3, 4, 5]] and img.image.flags.c_contiguous


@pytest.mark.parametrize(
    "array",
    [
        np.array([[0, 255, 7]], dtype=np.uint8),
        np.array([[0, 65535], [300, 1]], dtype=np.uint16),
        np.array([[0.5], [-2.0], [3.25]], dtype=np.float32),
    ],
)
def test_image_round_trips(array):
    header = Header.from_ns(1_700_000_000_000_000_123, "sonar_link")
    assert header == Header(1_700_000_000, 123, "sonar_link")
    img = decode_image(encode_image(array, header))
    assert img.header == header and img.image.dtype == array.dtype
    np.testing.assert_array_equal(img.image, array)


@pytest.mark.parametrize(
    "raw, match",
    [
        (image_cdr(1, 1, "rgb8", 0, 3, b"abc"), "unsupported encoding 'rgb8'"),
        (image_cdr(2, 3, "mono8", 0, 3, bytes(5)), "data has 5 bytes, expected step 3 x height 2 = 6"),
        (image_cdr(2, 2, "mono16", 0, 4, bytes(6)), "data has 6 bytes, expected step 4 x height 2 = 8"),
        (image_cdr(1, 3, "32FC1", 0, 8, bytes(8)), "step 8 < width 3 x 4 bytes per pixel"),
        (image_cdr(1, 1, "mono8", 2, 1, b"x"), "is_bigendian must be 0 or 1, got 2"),
        (image_cdr(0, 3, "mono8", 0, 3, b""), "size 3x0 outside"),
        (image_cdr(1, 9000, "mono8", 0, 9000, bytes(9000)), "size 9000x1 outside"),
        (image_cdr(4097, 4097, "mono8", 0, 4097, b""), "above 16777216 pixels"),  # before the data
        (image_cdr(2, 3, "mono8", 0, 3, bytes(6))[:-1], "truncated or malformed CDR"),
        (image_cdr(2, 3, "mono8", 0, 3, bytes(6))[:20], "truncated or malformed CDR"),
        (b"\x00\x01", "truncated or malformed CDR"),
        (b"\x05\x05\x00\x00" + bytes(40), "truncated or malformed CDR"),
    ],
)
def test_bad_images(raw, match):
    with pytest.raises(SourceError, match=match) as info:
        decode_image(raw)
    assert "\n" not in str(info.value) and "sensor_msgs/msg/Image" in str(info.value)


def test_encode_image_refuses_other_arrays():
    with pytest.raises(ImageError, match="cannot encode"):
        encode_image(np.zeros((2, 2, 3), np.uint8), HEADER)
    with pytest.raises(ImageError, match="cannot encode"):
        encode_image(np.zeros((2, 2), np.int32), HEADER)


DIRS = [(0.0, -0.5, 0.8660254), (0.0, 0.5, 0.8660254)]


def test_sonar_image_layout_and_round_trip():
    samples = np.array([[1, 2], [3, 4], [5, 6]], dtype=np.uint8)  # 3 ranges x 2 beams
    raw = encode_sonar_image(samples, DIRS, [1.0, 1.5, 2.0], HEADER, sound_speed=1480.0, frequency=1.2e6)
    msg = typestore().deserialize_cdr(raw, PROJECTED_SONAR_IMAGE)
    assert (
        msg.image.data.tolist() == [1, 2, 3, 4, 5, 6] and msg.image.beam_count == 2 and msg.image.dtype == 0
    )
    polar = decode_sonar_image(raw)
    assert polar.header == HEADER and polar.samples.tolist() == samples.tolist()
    np.testing.assert_allclose(polar.beam_directions, DIRS)
    assert polar.ranges.tolist() == [1.0, 1.5, 2.0]
    assert polar.sound_speed == 1480.0 and polar.frequency == pytest.approx(1.2e6)


@pytest.mark.parametrize("dtype", [np.uint16, np.int16, np.float32, np.float64])
def test_sonar_image_dtypes(dtype):
    samples = np.array([[0, 1], [-1 if np.dtype(dtype).kind != "u" else 2, 100]], dtype=dtype)
    polar = decode_sonar_image(encode_sonar_image(samples, DIRS, [2.0, 2.5], HEADER))
    assert polar.samples.dtype == dtype
    np.testing.assert_array_equal(polar.samples, samples)


def _sonar_msg(data: bytes, dtype=2, beams=2, n_dirs=2, n_ranges=2, big=False):
    t = typestore().types
    vec = t["geometry_msgs/msg/Vector3"]
    return serialize(
        t[PROJECTED_SONAR_IMAGE](
            header=t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id="s"
            ),
            ping_info=t["marine_acoustic_msgs/msg/PingInfo"](
                frequency=0.0,
                sound_speed=0.0,
                tx_beamwidths=np.zeros(0, np.float32),
                rx_beamwidths=np.zeros(0, np.float32),
            ),
            beam_directions=[vec(x=0.0, y=0.0, z=1.0)] * n_dirs,
            ranges=np.arange(n_ranges, dtype=np.float32),
            image=t["marine_acoustic_msgs/msg/SonarImageData"](
                is_bigendian=big, dtype=dtype, beam_count=beams, data=np.frombuffer(data, np.uint8)
            ),
        ),
        PROJECTED_SONAR_IMAGE,
    )


def test_sonar_image_big_endian():
    polar = decode_sonar_image(_sonar_msg(np.array([1, 258, 513, 65535], ">u2").tobytes(), big=True))
    assert polar.samples.dtype.isnative and polar.samples.tolist() == [[1, 258], [513, 65535]]


@pytest.mark.parametrize(
    "raw, match",
    [
        (_sonar_msg(bytes(7)), "image data has 7 bytes, expected 2 ranges x 2 beams x 2 = 8"),
        (_sonar_msg(bytes(8), beams=3), "beam_count 3 must be >= 1 and equal len\\(beam_directions\\) 2"),
        (_sonar_msg(bytes(0), beams=0, n_dirs=0), "beam_count 0"),
        (_sonar_msg(bytes(8), n_ranges=0), "0 ranges x 2 beams outside"),
        (_sonar_msg(bytes(8), dtype=10), "unknown image dtype 10"),
        (_sonar_msg(bytes(8))[:-3], "truncated or malformed CDR"),
    ],
)
def test_bad_sonar_images(raw, match):
    with pytest.raises(SourceError, match=match) as info:
        decode_sonar_image(raw)
    assert "\n" not in str(info.value) and PROJECTED_SONAR_IMAGE in str(info.value)


def _ping_msg(beams: int, frame_id: str, tx: int, rx: int):
    types = typestore().types
    vec = types["geometry_msgs/msg/Vector3"]
    return types[PROJECTED_SONAR_IMAGE](
        header=ros_header(Header(1, 2, frame_id)),
        ping_info=types["marine_acoustic_msgs/msg/PingInfo"](
            frequency=1.2e6,
            sound_speed=1500.0,
            tx_beamwidths=np.full(tx, 0.1, np.float32),
            rx_beamwidths=np.full(rx, 0.2, np.float32),
        ),
        beam_directions=[vec(x=0.0, y=0.01 * i, z=1.0) for i in range(beams)],
        ranges=np.array([1.0, 2.0], np.float32),
        image=types["marine_acoustic_msgs/msg/SonarImageData"](
            is_bigendian=False, dtype=0, beam_count=beams, data=np.zeros(2 * beams, np.uint8)
        ),
    )


@pytest.mark.parametrize("little", [True, False])
@pytest.mark.parametrize(
    ("beams", "frame_id", "tx", "rx"), [(1, "", 0, 0), (3, "s", 5, 3), (9, "sonar_x", 1, 9)]
)
def test_beam_directions_count_read_without_decoding(little, beams, frame_id, tx, rx):
    """The count read off the raw CDR (both byte orders, strings and sequences of any length before it)
    is the message's own."""
    cdr = bytes(
        typestore().serialize_cdr(
            _ping_msg(beams, frame_id, tx, rx), PROJECTED_SONAR_IMAGE, little_endian=little
        )
    )
    assert cdr[:2] == (b"\x00\x01" if little else b"\x00\x00")
    assert beam_directions_count(cdr) == beams
    assert beam_directions_count(cdr[:20]) is None  # ends before the count
    assert decode_sonar_image(cdr).beam_directions.shape == (beams, 3)


def test_too_many_beams_or_bytes_refused_before_decoding():
    """Above MAX_BEAMS directions (rosbags would build an object per beam) or MAX_LINK_BYTES, a
    one-line SourceError, without decoding the message; a message decoded already (a bag's) is held
    to MAX_BEAMS too."""
    cdr = bytearray(serialize(_ping_msg(2, "s", 0, 0), PROJECTED_SONAR_IMAGE))
    at = 4 + 8 + 4 + 4 + 8 + 4 + 4  # encapsulation, stamp, frame_id "s\0" (length, 2 bytes + pad), PingInfo
    assert struct.unpack_from("<I", cdr, at)[0] == 2
    struct.pack_into("<I", cdr, at, MAX_BEAMS + 1)
    with pytest.raises(SourceError, match=f"{MAX_BEAMS + 1} beam directions, above {MAX_BEAMS}$"):
        decode_sonar_image(bytes(cdr))
    huge = bytes(MAX_LINK_BYTES + 1)
    with pytest.raises(SourceError, match=f"{MAX_LINK_BYTES + 1} bytes, above the {MAX_LINK_BYTES}"):
        decode_image(huge)
    msg = _ping_msg(MAX_BEAMS + 1, "s", 0, 0)  # decoded already, as a bag's messages are
    with pytest.raises(SourceError, match=f"{MAX_BEAMS + 1} beam directions, above {MAX_BEAMS}$"):
        sonar_image_from_msg(msg)
