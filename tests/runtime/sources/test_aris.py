"""ARIS reader on the real sample.aris (6 frames, ARIS 1200 telephoto, 48 x 2000) and cut/corrupt copies."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest
from sonar_proposals.runtime.errors import SourceError
from sonar_proposals.runtime.sources.aris import SIGNATURE, aris_bearings_deg, aris_fan, open_aris

FRAME_BYTES = 1024 + 48 * 2000  # 97,024
C = 1435.933349609375  # the sample's sound speed (float32 in the frame headers)
RANGE_START = 4593e-6 * C / 2  # sample start delay 4593 us -> 3.29762 m
SAMPLE_LENGTH = 14e-6 * C / 2  # sample period 14 us -> 0.0100515 m
RANGE_STOP = RANGE_START + 2000 * SAMPLE_LENGTH  # 23.40069 m


def _raw_samples(path: Path, index: int) -> np.ndarray:
    """Frame ``index``'s samples as stored (SDK beam 0, the right-most, in column 0)."""
    data = path.read_bytes()[1024 + index * FRAME_BYTES + 1024 :][: 48 * 2000]
    return np.frombuffer(data, np.uint8).reshape(2000, 48)


def _copy(src: Path, dst: Path, size: int | None = None, patches: tuple = ()) -> Path:
    data = bytearray(src.read_bytes()[:size])
    for offset, fmt, value in patches:
        struct.pack_into("<" + fmt, data, offset, value)
    dst.write_bytes(bytes(data))
    return dst


def test_header_fields_match_the_reference_readme(aris_sample):
    with open_aris(aris_sample) as f:
        assert aris_sample.stat().st_size == 583_168 == 1024 + 6 * FRAME_BYTES
        assert (f.frame_count, f.truncated, f.beams, f.samples_per_beam) == (6, False, 48, 2000)
        assert f.header.version == SIGNATURE
        assert (f.header.frame_count, f.header.num_raw_beams, f.header.samples_per_channel) == (6, 48, 2000)
        h = f.first_header
    assert h.model == "ARIS 1200" and h.system_type == 2
    assert h.large_lens == 1 and h.table_name == "ARIS_Telephoto_48"
    assert (h.ping_mode, h.beams, h.samples_per_beam) == (1, 48, 2000)
    assert h.sound_speed == pytest.approx(1435.9, abs=0.05)
    assert (h.sample_period_us, h.sample_start_delay_us) == (14, 4593)
    assert h.range_start == pytest.approx(3.3, abs=0.005) and h.range_start == pytest.approx(RANGE_START)
    assert h.range_stop == pytest.approx(23.4, abs=0.005) and h.range_stop == pytest.approx(RANGE_STOP)
    assert h.sample_length == pytest.approx(0.0100515, abs=1e-7)


def test_frames_in_natural_beam_order_with_ranges(aris_sample):
    with open_aris(aris_sample) as f:
        frames = list(f)
    assert [fr.index for fr in frames] == list(range(6))
    assert [fr.header.frame_index for fr in frames] == list(range(6))
    times = [fr.stamp_ns for fr in frames]
    assert times[0] == 1_371_198_079_122_519_000 and all(b > a for a, b in zip(times, times[1:]))
    for fr in frames[:2]:
        assert fr.samples.shape == (2000, 48) and fr.samples.dtype == np.uint8
        np.testing.assert_array_equal(fr.samples, _raw_samples(aris_sample, fr.index)[:, ::-1])
    np.testing.assert_allclose(
        frames[0].ranges[[0, 1, 1999]], [RANGE_START, RANGE_START + SAMPLE_LENGTH, RANGE_STOP - SAMPLE_LENGTH]
    )


def test_fan_of_a_real_frame(aris_sample):
    with open_aris(aris_sample) as f:
        frame = f.read_frame(3)
    fan = aris_fan(frame)
    g = fan.geometry
    # Default: the fan fills 480 rows: far arc at 23.40069 m on the boresight down to the near corners
    # at 3.29762 cos 7.487 deg = 3.26951 m -> 0.041940 m/px; width 2 * 23.40069 sin 7.487 deg = 145.4 px.
    assert fan.image.shape == (480, 146) and fan.image.dtype == np.uint8
    assert g.metres_per_pixel == pytest.approx(0.041940, abs=2e-6)
    assert (g.apex_x, g.orientation_deg) == (73.0, 0.0)
    assert g.apex_y == pytest.approx(RANGE_STOP / g.metres_per_pixel)
    assert fan.stamp_ns == frame.stamp_ns
    ys, xs = np.nonzero(fan.image)
    rng, brg = g.range_bearing(xs + 0.5, ys + 0.5)
    m = g.metres_per_pixel
    assert RANGE_STOP - m <= rng.max() <= RANGE_STOP  # far arc at the window's end within one pixel
    assert RANGE_START <= rng.min() <= RANGE_START + m
    # Outer beam edges: the table's -7.487 / +7.487 deg, within one pixel's angle at the far range.
    one_pixel_deg = math.degrees(m / RANGE_STOP)
    assert brg.min() == pytest.approx(-7.487, abs=one_pixel_deg)
    assert brg.max() == pytest.approx(7.487, abs=one_pixel_deg)


def test_beams_land_at_the_tables_angles(aris_sample):
    with open_aris(aris_sample) as f:
        frame = f.read_frame(0)
    bearings = aris_bearings_deg(frame.header)
    assert bearings[0] == -7.339 and bearings[47] == 7.339  # SDK beam 47 (port) .. beam 0 (starboard)
    fine = aris_fan(frame, metres_per_pixel=0.01)
    g = fine.geometry
    raw = _raw_samples(aris_sample, 0)
    # At about 20 m, the pixel at the table's centre angle of SDK beam k carries a sample of that beam
    # (column k of the stored data), from the range row that contains the pixel's centre.
    for sdk_beam, table_angle in ((0, -7.339), (10, -4.29), (24, 0.160), (47, 7.339)):
        bearing = -table_angle  # the SDK's angles grow to port; bearings grow to starboard
        x = g.apex_x + 20.0 * math.sin(math.radians(bearing)) / g.metres_per_pixel
        y = g.apex_y - 20.0 * math.cos(math.radians(bearing)) / g.metres_per_pixel
        r, _ = g.range_bearing(math.floor(x) + 0.5, math.floor(y) + 0.5)
        row = int((r - RANGE_START) // SAMPLE_LENGTH)
        assert fine.image[math.floor(y), math.floor(x)] == raw[row, sdk_beam]


def test_truncated_file_yields_good_frames_then_names_the_frame(aris_sample, tmp_path):
    cut = _copy(aris_sample, tmp_path / "cut.aris", size=1024 + 3 * FRAME_BYTES + 1024 + 500)
    got = []
    with open_aris(cut) as f:
        assert (f.frame_count, f.truncated) == (3, True)
        with pytest.raises(SourceError, match=r"cut\.aris: frame 3 is truncated: 500 of 96000 sample bytes"):
            for frame in f:
                got.append(frame.index)
    assert got == [0, 1, 2]
    in_header = _copy(aris_sample, tmp_path / "h.aris", size=1024 + 5 * FRAME_BYTES + 100)
    with (
        open_aris(in_header) as f,
        pytest.raises(SourceError, match="frame 5 is truncated: 100 of 1024 header"),
    ):
        list(f)


def test_corrupt_frame_header_after_good_frames(aris_sample, tmp_path):
    bad = _copy(aris_sample, tmp_path / "sig.aris", patches=((1024 + 2 * FRAME_BYTES + 12, "I", 0xDEADBEEF),))
    got = []
    with open_aris(bad) as f, pytest.raises(SourceError, match=r"sig\.aris: frame 2: bad frame signature"):
        for frame in f:
            got.append(frame.index)
    assert got == [0, 1]
    shape = _copy(aris_sample, tmp_path / "shape.aris", patches=((1024 + 4 * FRAME_BYTES + 468, "I", 1000),))
    with open_aris(shape) as f, pytest.raises(SourceError, match="frame 4: 48 beams x 1000 samples"):
        list(f)


@pytest.mark.parametrize(
    ("offset", "fmt", "value", "text"),
    [
        (468, "I", 0xFFFFFFFF, "samples per beam 4294967295 outside"),
        (468, "I", 0, "samples per beam 0 outside"),
        (436, "I", 99, "unknown ping mode 99"),
        (464, "f", float("nan"), "sound speed"),
    ],
)
def test_absurd_first_frame_header_raises_at_open(aris_sample, tmp_path, offset, fmt, value, text):
    bad = _copy(aris_sample, tmp_path / "bad.aris", patches=((1024 + offset, fmt, value),))
    with pytest.raises(SourceError, match=rf"bad\.aris: frame 0: {text}"):
        open_aris(bad)


def test_raw_frames_are_reordered_as_the_sdk_does(aris_sample, tmp_path):
    """The sample's frames turned back into the order the sonar sends (ping mode 1: 3 pings of 16
    channels; aris_reorder.py) with ReorderedSamples = 0 read as the original; in ping mode 2 they are
    refused."""
    from sonar_proposals.runtime.sources.aris_reorder import CHANNEL_GROUP

    data = bytearray(aris_sample.read_bytes())
    with open_aris(aris_sample) as f:
        want = [fr.samples for fr in f]
        s, b = f.samples_per_beam, f.beams
    pings = b // 16
    for i in range(len(want)):
        head = 1024 + i * FRAME_BYTES
        ordered = np.frombuffer(bytes(data[head + 1024 : head + FRAME_BYTES]), np.uint8).reshape(s, b)
        raw = ordered.reshape(s, 16, pings)[:, list(CHANNEL_GROUP), :].transpose(
            2, 0, 1
        )  # [ping, sample, channel]
        data[head + 1024 : head + FRAME_BYTES] = np.ascontiguousarray(raw).tobytes()
        struct.pack_into("<I", data, head + 516, 0)
    raw_file = tmp_path / "raw.aris"
    raw_file.write_bytes(bytes(data))
    with open_aris(raw_file) as f:
        got = [fr.samples for fr in f]
    assert len(got) == len(want) and all(np.array_equal(g, w) for g, w in zip(got, want, strict=True))
    assert not np.array_equal(
        np.frombuffer(bytes(data[2048 : 2048 + s * b]), np.uint8), want[0][:, ::-1].ravel()
    )
    struct.pack_into("<I", data, 1024 + 436, 2)  # ping mode 2 (48 beams too): no known reordering
    raw_file.write_bytes(bytes(data))
    with pytest.raises(SourceError, match="raw.aris: frame 0: samples are not reordered .* ping mode 2"):
        open_aris(raw_file)


def test_not_an_aris_file(tmp_path):
    short = tmp_path / "short.aris"
    short.write_bytes(b"\0" * 100)
    with pytest.raises(SourceError, match=r"short\.aris: not an ARIS file: 100 bytes"):
        open_aris(short)
    other = tmp_path / "other.aris"
    other.write_bytes(b"\x89PNG" + b"\0" * 3000)
    with pytest.raises(SourceError, match="signature"):
        open_aris(other)
    with pytest.raises(SourceError, match="missing.aris: cannot open"):
        open_aris(tmp_path / "missing.aris")


def test_frame_index_out_of_range(aris_sample):
    with open_aris(aris_sample) as f, pytest.raises(SourceError, match="no frame 6"):
        f.read_frame(6)


def test_model_without_a_table(aris_sample, tmp_path):
    # Ping mode 6 (64 beams) with the telephoto lens: no SDK table. 64 x 1500 = 96,000 bytes still fit.
    patched = _copy(
        aris_sample,
        tmp_path / "tele64.aris",
        patches=((1024 + 436, "I", 6), (1024 + 468, "I", 1500), (1024 + 484, "I", 1)),
    )
    with open_aris(patched) as f:
        frame = f.read_frame(0)
    assert frame.samples.shape == (1500, 64)
    with pytest.raises(SourceError, match=r"no beam-angle table for ARIS 3000 \(64 beams, telephoto lens\)"):
        aris_fan(frame)
