"""ARIS header decoding on hand-built 1024-byte headers (values placed at FrameHeader.h offsets)."""

from __future__ import annotations

import struct

import pytest
from sonar_proposals.runtime.sources.aris_headers import SIGNATURE, ArisFileHeader, ArisFrameHeader


def _frame_header() -> bytes:
    values = {
        (12, "I"): SIGNATURE,
        (4, "Q"): 1_700_000_000_123_456,
        (436, "I"): 3,  # ping mode 3: 96 beams
        (452, "I"): 20,  # sample period, us
        (464, "f"): 1500.0,  # sound speed, m/s
        (468, "I"): 1000,  # samples per beam
        (476, "I"): 2000,  # sample start delay, us
        (480, "I"): 0,  # standard lens
        (484, "I"): 0,  # ARIS 1800
        (516, "I"): 1,  # reordered
    }
    buf = bytearray(1024)
    for (offset, fmt), v in values.items():
        struct.pack_into("<" + fmt, buf, offset, v)
    return bytes(buf)


def test_frame_header_fields_and_ranges():
    h = ArisFrameHeader.parse(_frame_header())
    assert (h.version, h.frame_time_us, h.ping_mode, h.beams) == (SIGNATURE, 1_700_000_000_123_456, 3, 96)
    assert (h.model, h.table_name, h.problem()) == ("ARIS 1800", "ARIS1800_96", None)
    # 2000 us * 1500 m/s / 2 = 1.5 m; 20 us -> 0.015 m per sample; 1000 samples -> 15 m more.
    assert h.range_start == pytest.approx(1.5)
    assert h.sample_length == pytest.approx(0.015)
    assert h.range_stop == pytest.approx(16.5)


@pytest.mark.parametrize(
    ("field", "value", "text"),
    [
        ((12, "I"), 0, "bad frame signature 0x00000000"),
        ((436, "I"), 0, "unknown ping mode 0"),
        ((468, "I"), 16385, "samples per beam 16385 outside 1..16384"),
        ((464, "f"), 340.0, "sound speed 340.0 m/s"),
        ((452, "I"), 0, "sample period 0 us"),
    ],
)
def test_frame_header_problems(field, value, text):
    assert text in ArisFrameHeader.parse(_patched(field, value)).problem()


def test_samples_not_reordered_are_a_problem_only_where_no_reordering_is_known():
    raw = bytearray(_patched((516, "I"), 0))  # ping mode 3: the SDK reorders it
    assert ArisFrameHeader.parse(bytes(raw)).problem() is None
    struct.pack_into("<I", raw, 436, 2)  # ping mode 2: 48 beams, no reordering in the SDK
    problem = ArisFrameHeader.parse(bytes(raw)).problem()
    assert "not reordered (ReorderedSamples = 0) and ping mode 2 has no known reordering" in problem


def _patched(field, value) -> bytes:
    buf = bytearray(_frame_header())
    struct.pack_into("<" + field[1], buf, field[0], value)
    return bytes(buf)


def test_file_header_strings_and_counts():
    buf = bytearray(1024)
    struct.pack_into("<III", buf, 0, SIGNATURE, 7, 15)
    struct.pack_into("<I", buf, 16, 128)
    struct.pack_into("<I", buf, 44, 4242)
    buf[48:58] = b"2024-01-02"
    buf[80:85] = b"tank\0"
    h = ArisFileHeader.parse(bytes(buf))
    assert (h.version, h.frame_count, h.frame_rate, h.num_raw_beams) == (SIGNATURE, 7, 15, 128)
    assert (h.serial_number, h.date, h.header_id) == (4242, "2024-01-02", "tank")
