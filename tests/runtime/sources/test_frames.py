"""runtime/sources/frames.py: every kind of input as one iterator of SourceFrame (real files)."""

from __future__ import annotations

import numpy as np
import pytest
from sonar_proposals.runtime.errors import SourceError
from sonar_proposals.runtime.png import write_png
from sonar_proposals.runtime.ros2.messages import Header, encode_image
from sonar_proposals.runtime.ros2.msgtypes import IMAGE
from sonar_proposals.runtime.sources.aris import aris_fan, open_aris
from sonar_proposals.runtime.sources.bag_write import write_bag
from sonar_proposals.runtime.sources.frames import (
    ArisFrames,
    BagFrames,
    PngFrames,
    SyntheticFrames,
    synth_config,
)
from sonar_proposals.runtime.synth import synth_frame


@pytest.mark.parametrize("preload", [False, True])
def test_png_frames_keep_going_past_a_bad_file(tmp_path, preload):
    a = np.full((3, 4), 7, np.uint8)
    write_png(tmp_path / "a.png", a)
    (tmp_path / "b.png").write_bytes(b"not a png")
    src = PngFrames([tmp_path / "a.png", tmp_path / "b.png", tmp_path / "c.png"], preload=preload)
    for _ in range(2):  # iterable again (--loop)
        frames = list(src)
        assert [f.name for f in frames] == ["a", "b", "c"] and not src.recorded
        np.testing.assert_array_equal(frames[0].image, a)
        assert frames[0].geometry is None and frames[0].stamp_ns is None and frames[0].error is None
        assert frames[1].image is None and "b.png" in frames[1].error and not frames[1].fatal
        assert frames[2].image is None and "c.png" in frames[2].error and not frames[2].fatal


def test_synthetic_frames_carry_their_geometry():
    src = SyntheticFrames(3, (64, 96), seed=5)
    frames = list(src)
    assert [f.name for f in frames] == ["synthetic-5", "synthetic-6", "synthetic-7"]
    sf = synth_frame(6, synth_config(64, 96))
    np.testing.assert_array_equal(frames[1].image, sf.image)
    assert (
        frames[1].geometry.apex_x == sf.apex_x and frames[1].geometry.metres_per_pixel == sf.metres_per_pixel
    )


def test_aris_frames_named_by_stem_and_index(aris_sample):
    src = ArisFrames(aris_sample)
    assert src.recorded and src.frame_count == 6
    frames = list(src)
    assert [f.name for f in frames] == [f"sample#{i}" for i in range(6)]
    with open_aris(aris_sample) as f:
        fans = [aris_fan(fr) for fr in f]
    for got, fan in zip(frames, fans):
        np.testing.assert_array_equal(got.image, fan.image)
        assert got.geometry == fan.geometry and got.stamp_ns == fan.stamp_ns
    assert frames[0].stamp_ns == 1371198079122519000  # the recording PC's FrameTime of frame 0, in ns


def test_truncated_aris_gives_the_good_frames_then_a_fatal_one(aris_sample, tmp_path):
    cut = tmp_path / "cut.aris"
    frame_size = 1024 + 48 * 2000
    cut.write_bytes(aris_sample.read_bytes()[: 1024 + 3 * frame_size + 5000])
    frames = list(ArisFrames(cut))
    assert [f.name for f in frames] == ["cut#0", "cut#1", "cut#2", "cut#3"]
    assert all(f.image is not None for f in frames[:3])
    last = frames[3]
    assert last.image is None and last.fatal
    assert last.error == f"{cut}: frame 3 is truncated: 3976 of 96000 sample bytes"


def test_a_later_frame_without_a_beam_table_names_the_file(aris_sample, tmp_path):
    """Every frame a 64-beam standard-lens frame of the same size (ping mode 6, 1500 samples), then frame
    3 claims the telephoto lens, for which 64 beams have no table (runtime/sources/aris_beams.py): its
    fatal error names the file and the frame, as the opening checks do (offsets of
    runtime/sources/aris_headers.py)."""
    import struct

    data = bytearray(aris_sample.read_bytes())
    frame_size = 1024 + 48 * 2000
    for i in range(6):
        at = 1024 + i * frame_size
        struct.pack_into("<I", data, at + 436, 6)  # ping_mode: 64 beams
        struct.pack_into("<I", data, at + 468, 1500)  # samples_per_beam: 64 x 1500 = 48 x 2000 bytes
        struct.pack_into("<I", data, at + 480, 3 == i)  # large_lens: frame 3 only
    path = tmp_path / "lens.aris"
    path.write_bytes(bytes(data))
    frames = list(ArisFrames(path))
    assert [f.image is not None for f in frames] == [True, True, True, False]
    assert frames[3].fatal
    assert frames[3].error == f"{path}: frame 3: no beam-angle table for ARIS 1200 (64 beams, telephoto lens)"


def test_opening_problems_raise_before_any_frame(tmp_path):
    with pytest.raises(SourceError, match="cannot open"):
        ArisFrames(tmp_path / "none.aris")
    bag = tmp_path / "bag"
    write_bag(bag, "/img", IMAGE, [(5, encode_image(np.zeros((2, 2), np.uint8), Header(1, 2, "s")))], "mcap")
    with pytest.raises(SourceError, match="no topic '/other'; the bag has /img"):
        BagFrames(bag, "/other")
    (f,) = BagFrames(bag, "/img")
    assert f.name == "bag#0" and f.stamp_ns == 1_000_000_002 and f.geometry is None


def test_corrupt_bag_message_ends_the_source(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from sonar_proposals.runtime.ros2.msgtypes import typestore

    good = encode_image(np.ones((2, 3), np.uint8), Header(1, 0, "s"))
    path = tmp_path / "rec"
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        c = w.add_connection("/img", IMAGE, typestore=typestore())
        for i, payload in enumerate([good, b"\x00\x01\x00\x00junk", good]):
            w.write(c, i, payload)
    frames = list(BagFrames(path, "/img"))
    assert [f.name for f in frames] == ["rec#0", "rec#1"]
    assert frames[1].fatal and frames[1].error.startswith(
        f"{path}: /img message 1: corrupt sensor_msgs/msg/Image"
    )


def _one_frame_aris(path, start_delay_us: int) -> None:
    """A valid 1-frame telephoto ARIS 1200 file (48 beams, 128 samples of 4 us at 1500 m/s): its window
    is 0.384 m deep and starts at 1500 * start_delay / 2 m."""
    import struct

    from sonar_proposals.runtime.sources.aris import SIGNATURE

    file_header = bytearray(1024)
    struct.pack_into("<I", file_header, 0, SIGNATURE)
    frame_header = bytearray(1024)
    fields = [(12, "I", SIGNATURE), (436, "I", 1), (452, "I", 4), (464, "f", 1500.0), (468, "I", 128)]
    fields += [(476, "I", start_delay_us), (480, "I", 1), (516, "I", 1)]
    for off, fmt, v in fields:
        struct.pack_into("<" + fmt, frame_header, off, v)
    path.write_bytes(bytes(file_header) + bytes(frame_header) + bytes(128 * 48))


def test_aris_frame_whose_fan_cannot_be_drawn_is_one_error(tmp_path):
    # 60.0-60.384 m at 15 degrees: 480 rows for 0.4 m of range make a fan ~8400 pixels wide (> MAX_WIDTH)
    p = tmp_path / "far.aris"
    _one_frame_aris(p, 80000)
    frames = list(ArisFrames(p))
    assert len(frames) == 1 and frames[0].fatal and frames[0].image is None
    assert frames[0].error.startswith(f"{p}: frame 0: no fan image: ")


def test_fifo_named_aris_is_refused_without_blocking(tmp_path):
    import os
    import subprocess
    import sys

    fifo = tmp_path / "pipe.aris"
    os.mkfifo(fifo)
    code = f"from sonar_proposals.runtime.sources.aris import open_aris\nopen_aris({str(fifo)!r})"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    assert out.returncode != 0 and f"{fifo}: not a regular file" in out.stderr
