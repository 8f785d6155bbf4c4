"""FrameSource.read_range (runtime/sources/frames.py): frames start..stop-1 of a recording without the
ones before, each bad frame its own error (real ARIS sample, real bags, real PNG files)."""

from __future__ import annotations

import numpy as np
from sonar_proposals.runtime.png import write_png
from sonar_proposals.runtime.ros2.messages import Header, encode_image
from sonar_proposals.runtime.ros2.msgtypes import IMAGE
from sonar_proposals.runtime.sources.aris import FILE_HEADER_SIZE, open_aris
from sonar_proposals.runtime.sources.bag import open_bag
from sonar_proposals.runtime.sources.frames import ArisFrames, BagFrames, PngFrames


def _same(a, b) -> None:
    assert a.name == b.name and a.stamp_ns == b.stamp_ns and a.geometry == b.geometry
    np.testing.assert_array_equal(a.image, b.image)


def test_aris_range_seeks_and_matches_iteration(aris_sample):
    src = ArisFrames(aris_sample)
    every = list(src)
    assert len(src) == 6
    for start, stop in ((0, 6), (2, 5), (5, 99), (4, 4)):
        got = list(src.read_range(start, stop))
        assert [f.name for f in got] == [f"sample#{i}" for i in range(start, min(stop, 6))]
        for f in got:
            _same(f, every[int(f.name.split("#")[1])])


def test_aris_damaged_frame_is_one_error_and_the_next_are_read(aris_sample, tmp_path):
    with open_aris(aris_sample) as f:
        size = f.frame_size
    data = bytearray(aris_sample.read_bytes())
    data[FILE_HEADER_SIZE + 2 * size + 12 : FILE_HEADER_SIZE + 2 * size + 16] = b"\0\0\0\0"  # signature
    bad = tmp_path / "sample.aris"
    bad.write_bytes(bytes(data))
    every = list(ArisFrames(aris_sample))
    iterated = list(ArisFrames(bad))
    assert len(iterated) == 3 and iterated[2].fatal  # iteration stops there (sonar-detect)
    got = list(ArisFrames(bad).read_range(0, 6))
    assert [f.error is None for f in got] == [True, True, False, True, True, True]
    assert got[2].error == iterated[2].error and "frame 2: bad frame signature" in got[2].error
    assert not got[2].fatal and got[2].name == "sample#2"
    for i in (0, 1, 3, 4, 5):
        _same(got[i], every[i])


def test_truncated_aris_counts_its_partial_frame(aris_sample, tmp_path):
    with open_aris(aris_sample) as f:
        size = f.frame_size
    cut = tmp_path / "cut.aris"
    cut.write_bytes(aris_sample.read_bytes()[: FILE_HEADER_SIZE + 3 * size + 100])
    src = ArisFrames(cut)
    assert len(src) == 4 and src.frame_count == 3
    got = list(src.read_range(2, 10))
    assert got[0].error is None and "frame 3 is truncated" in got[1].error and len(got) == 2


def test_png_range(tmp_path):
    paths = []
    for i in range(4):
        paths.append(tmp_path / f"f{i}.png")
        write_png(paths[-1], np.full((3, 4), i, np.uint8))
    for preload in (False, True):
        src = PngFrames(paths, preload=preload)
        assert len(src) == 4
        got = list(src.read_range(1, 3))
        assert [f.name for f in got] == ["f1", "f2"] and int(got[1].image[0, 0]) == 2


def test_bag_range_skips_without_decoding_and_goes_past_a_bad_message(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from sonar_proposals.runtime.ros2.msgtypes import typestore

    images = [np.full((2, 3), i, np.uint8) for i in range(4)]
    payloads = [encode_image(img, Header(1, i, "s")) for i, img in enumerate(images)]
    payloads[1] = b"\x00\x01\x00\x00junk"
    path = tmp_path / "rec"
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        c = w.add_connection("/img", IMAGE, typestore=typestore())
        for i, payload in enumerate(payloads):
            w.write(c, i, payload)
    src = BagFrames(path, "/img")
    assert len(src) == 4
    got = list(src.read_range(0, 4))
    assert [f.name for f in got] == ["rec#0", "rec#1", "rec#2", "rec#3"]
    assert got[1].image is None and not got[1].fatal and "/img message 1: corrupt" in got[1].error
    for i in (0, 2, 3):
        np.testing.assert_array_equal(got[i].image, images[i])
    tail = list(src.read_range(2, 3))  # message 1 is read but never decoded
    assert [f.name for f in tail] == ["rec#2"] and tail[0].error is None
    with open_bag(path) as bag:
        assert [f.index for f in bag.frames("/img", start=2)] == [2, 3]
        assert bag.message_count("/img") == 4
