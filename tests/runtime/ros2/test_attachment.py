"""GIDs and the 33-byte attachment, against the real captures of RMW_ZENOH.md."""

from __future__ import annotations

import struct

import pytest
import zenoh.ext
from sonar_proposals.runtime.errors import SourceError
from sonar_proposals.runtime.ros2.attachment import (
    ATTACHMENT_SIZE,
    Attachment,
    SequenceCounter,
    decode,
    gid_of_token,
)

TALKER_TOKEN = (
    "@ros2_lv/87/78cf7f7f723020cd89f943acf3eb2710/0/11/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
    "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,"
)
TALKER_ATTACHMENT = bytes.fromhex("0300000000000000dca5f02d39ace8181031b1bb10e2fda68e3b7018e216540748")
CAM2IMAGE_TOKEN = (
    "@ros2_lv/77/1b98790c445491809533e78cc3304fd5/0/10/MP/%/%/cam2image/%lyrg%image_raw/"
    "sensor_msgs::msg::dds_::Image_/RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47/"
    "::2,10:,:,:,,/backends:cpu:"
)


def test_gid_of_captured_tokens():
    assert gid_of_token(TALKER_TOKEN).hex() == "31b1bb10e2fda68e3b7018e216540748"
    assert gid_of_token(CAM2IMAGE_TOKEN).hex() == "3d71c655915d7801d6885bcb18590281"


def test_decode_captured_attachment():
    att = decode(TALKER_ATTACHMENT)
    assert att.sequence == 3
    assert att.timestamp_ns == 0x18E8AC392DF0A5DC  # bytes dc a5 f0 2d 39 ac e8 18, little-endian
    assert att.gid == gid_of_token(TALKER_TOKEN)
    assert att.encode() == TALKER_ATTACHMENT
    assert ATTACHMENT_SIZE == 33


def test_layout_equals_zenoh_ext_serialization():
    gid = bytes(range(16))
    mine = Attachment(7, 1_700_000_000_123_456_789, gid).encode()
    theirs = zenoh.ext.z_serialize(
        (zenoh.ext.Int64(7), zenoh.ext.Int64(1_700_000_000_123_456_789), gid)
    ).to_bytes()
    assert mine == theirs == struct.pack("<qqB", 7, 1_700_000_000_123_456_789, 16) + gid


@pytest.mark.parametrize(
    "data, match",
    [
        (None, "no attachment"),
        (b"", "0 bytes, expected 33"),
        (TALKER_ATTACHMENT[:32], "32 bytes, expected 33"),
        (TALKER_ATTACHMENT + b"\x00", "34 bytes, expected 33"),
        (TALKER_ATTACHMENT[:16] + b"\x08" + TALKER_ATTACHMENT[17:], "GID length byte 0x08"),
    ],
)
def test_bad_attachments(data, match):
    with pytest.raises(SourceError, match=match) as info:
        decode(data)
    assert "\n" not in str(info.value)


def test_sequence_counter():
    c = SequenceCounter(bytes(16))
    a, b = c.next(100), c.next(200)
    assert (a.sequence, a.timestamp_ns, b.sequence, b.timestamp_ns) == (1, 100, 2, 200)
    assert c.next().timestamp_ns > 1_600_000_000 * 10**9
    with pytest.raises(ValueError):
        SequenceCounter(bytes(15))
