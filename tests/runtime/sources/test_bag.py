"""runtime/sources/bag.py and bag_write.py: real bags written with rosbags in tmp_path (ROS 2 sqlite3
and mcap folders, their storage files alone, ROS 1 .bag), read back as frames."""

from __future__ import annotations

import numpy as np
import pytest
from sonar_proposals.protocol import FanGeometry
from sonar_proposals.runtime.errors import SourceError
from sonar_proposals.runtime.ros2.messages import Header, encode_image, serialize
from sonar_proposals.runtime.ros2.msgtypes import IMAGE, PROJECTED_SONAR_IMAGE, STRING, typestore
from sonar_proposals.runtime.sources.aris import aris_fan, open_aris
from sonar_proposals.runtime.sources.bag import bag_stem, open_bag
from sonar_proposals.runtime.sources.bag_write import (
    STORAGES,
    aris_sonar_messages,
    beam_directions,
    write_bag,
)
from sonar_proposals.runtime.sources.frames import synth_config
from sonar_proposals.runtime.synth import synth_frame

SMALL = synth_config(40, 30)


def _bag_path(tmp_path, storage, name="b"):
    return tmp_path / (f"{name}.bag" if storage == "ros1" else name)


def _synthetic_images():
    """mono8, mono16 and 32FC1 versions of two synthetic frames (native scales: x257, /255)."""
    base = [synth_frame(s, SMALL).image for s in (1, 2)]
    return {
        "mono8": base,
        "mono16": [b.astype(np.uint16) * 257 for b in base],
        "32FC1": [b.astype(np.float32) / 255.0 for b in base],
    }


@pytest.mark.parametrize("storage", STORAGES)
def test_image_bags_round_trip_in_native_dtype(tmp_path, storage):
    stamps = [1_700_000_000_000_000_001, 1_700_000_000_200_000_002]
    for encoding, images in _synthetic_images().items():
        path = _bag_path(tmp_path, storage, encoding)
        payloads = [(s + 5, encode_image(img, Header.from_ns(s, "fls"))) for s, img in zip(stamps, images)]
        assert write_bag(path, "/sonar/image", IMAGE, payloads, storage) == 2
        with open_bag(path) as bag:
            assert bag.topics == {"/sonar/image": IMAGE}
            frames = list(bag.frames("/sonar/image"))
        assert [f.index for f in frames] == [0, 1]
        assert [f.stamp_ns for f in frames] == stamps  # the header stamp, not the receive time
        for f, img in zip(frames, images):
            assert f.geometry is None and f.image.dtype == img.dtype and f.image.shape == (30, 40)
            np.testing.assert_array_equal(f.image, img)
    assert bag_stem(_bag_path(tmp_path, storage, "mono8")) == "mono8"


def test_single_storage_files_and_receive_time_fallback(tmp_path):
    img = np.arange(12, dtype=np.uint8).reshape(3, 4)
    for storage, suffix in (("sqlite3", "db3"), ("mcap", "mcap")):
        folder = tmp_path / storage
        write_bag(folder, "/img", IMAGE, [(777, encode_image(img, Header(0, 0, "x")))], storage)
        (file,) = folder.glob(f"*.{suffix}")
        with open_bag(file) as bag:
            (f,) = bag.frames("/img")
        assert f.stamp_ns == 777 and bag_stem(file) == storage  # header stamp 0: the bag's receive time
        np.testing.assert_array_equal(f.image, img)


@pytest.fixture(scope="module")
def aris_frames(aris_sample):
    with open_aris(aris_sample) as f:
        return [(fr.stamp_ns, aris_fan(fr)) for fr in f]


@pytest.mark.parametrize("storage", STORAGES)
def test_projected_sonar_image_bag_from_aris_gives_the_aris_fan(tmp_path, storage, aris_sample, aris_frames):
    path = _bag_path(tmp_path, storage)
    assert (
        write_bag(path, "/sonar/raw", PROJECTED_SONAR_IMAGE, aris_sonar_messages(aris_sample), storage) == 6
    )
    with open_bag(path) as bag:
        assert bag.topics == {"/sonar/raw": PROJECTED_SONAR_IMAGE}
        frames = list(bag.frames("/sonar/raw"))
    assert len(frames) == 6
    for f, (stamp, fan) in zip(frames, aris_frames):
        assert f.stamp_ns == stamp and f.image.dtype == np.uint8
        np.testing.assert_array_equal(f.image, fan.image)
        g = f.geometry
        assert isinstance(g, FanGeometry) and g.apex_x == 73.0 and g.orientation_deg == 0.0
        # The sample recording's window is 3.2976 .. 23.4007 m; the fan fills 480 rows, its far arc at row 0.
        assert g.apex_y * g.metres_per_pixel == pytest.approx(23.4007, abs=1e-3)
        assert g.apex_y == pytest.approx(fan.geometry.apex_y, rel=1e-6)
        assert g.metres_per_pixel == pytest.approx(fan.geometry.metres_per_pixel, rel=1e-6)


def test_beam_directions_point_to_the_bearings():
    d = beam_directions([-30.0, 0.0, 90.0])
    np.testing.assert_allclose(d, [[0, -0.5, np.sqrt(3) / 2], [0, 0, 1], [0, 1, 0]], atol=1e-12)


def _raw_bag(path, conns):
    """A ROS 2 mcap bag of ``{topic: (msgtype, [payload bytes, ...])}`` written as given."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for topic, (msgtype, payloads) in conns.items():
            c = w.add_connection(topic, msgtype, typestore=typestore())
            for i, p in enumerate(payloads):
                w.write(c, 1000 + i, p)


def _rgb8() -> bytes:
    types = typestore().types
    msg = types[IMAGE](
        header=types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="cam"
        ),
        height=2,
        width=2,
        encoding="rgb8",
        is_bigendian=0,
        step=6,
        data=np.zeros(12, np.uint8),
    )
    return serialize(msg, IMAGE)


def test_errors_are_one_line_naming_the_bag(tmp_path):
    good = encode_image(np.full((4, 5), 9, np.uint8), Header(3, 0, "s"))
    text = serialize(typestore().types[STRING](data="hello"), STRING)
    path = tmp_path / "mixed"
    _raw_bag(
        path,
        {
            "/img": (IMAGE, [good, good, good[:30], good]),
            "/rgb": (IMAGE, [_rgb8()]),
            "/chat": (STRING, [text]),
        },
    )
    with open_bag(path) as bag:
        with pytest.raises(SourceError) as e:
            bag.check_topic("/nope")
        assert str(e.value) == (
            f"{path}: no topic '/nope'; the bag has /chat (std_msgs/msg/String), "
            "/img (sensor_msgs/msg/Image), /rgb (sensor_msgs/msg/Image)"
        )
        with pytest.raises(SourceError, match="topic /chat has type std_msgs/msg/String, not one of"):
            bag.check_topic("/chat")
        got = []
        with pytest.raises(SourceError) as e:
            for f in bag.frames("/img"):
                got.append(f.index)
        assert got == [0, 1]  # the good messages before the corrupt one come first
        msg = str(e.value)
        assert msg.startswith(f"{path}: /img message 2: corrupt sensor_msgs/msg/Image") and "\n" not in msg
        with pytest.raises(SourceError) as e:
            next(bag.frames("/rgb"))
        assert str(e.value).startswith(
            f"{path}: /rgb message 0: sensor_msgs/msg/Image: unsupported encoding 'rgb8'"
        )
    for bad, what in (
        (tmp_path / "missing.bag", "no such bag file or folder"),
        (tmp_path, "not a bag (no metadata.yaml in the folder)"),
    ):
        with pytest.raises(
            SourceError, match="^" + str(bad) + ": " + what.replace("(", r"\(").replace(")", r"\)")
        ):
            open_bag(bad)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file" * 10)
    with pytest.raises(SourceError, match=f"^{junk}: not a readable bag: "):
        open_bag(junk)


def test_unknown_storage_is_refused(tmp_path):
    with pytest.raises(SourceError, match="unknown bag storage 'zip'"):
        write_bag(tmp_path / "x", "/t", IMAGE, [], "zip")


def _one_line_error(path, read) -> str:
    """The SourceError ``read()`` raises: one line, naming ``path`` (the bag, or its folder)."""
    with pytest.raises(SourceError) as e:
        read()
    msg = str(e.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg, msg
    return msg


def _read_all(path):
    with open_bag(path) as bag:
        return [f.index for f in bag.frames("/img")]


def _image_bag(tmp_path, storage):
    tmp_path.mkdir()
    path = _bag_path(tmp_path, storage)
    frames = [(1000 + i, encode_image(np.full((4, 5), i, np.uint8), Header(3, 0, "s"))) for i in range(3)]
    write_bag(path, "/img", IMAGE, frames, storage)
    assert _read_all(path) == [0, 1, 2]
    return path


def test_corrupt_files_are_one_line_errors(tmp_path):
    """Bytes that make rosbags' own parsers fail with other exception types (found by fuzzing: a
    truncated mcap, a byte of a ROS 1 header record's field name, a metadata.yaml edited) are
    SourceErrors naming the bag."""
    mcap = _image_bag(tmp_path / "m", "mcap")
    storage = next(mcap.glob("*.mcap"))
    alone = tmp_path / "alone.mcap"
    alone.write_bytes(storage.read_bytes()[:8])  # the magic and nothing after it
    assert "not a readable bag: corrupt file (TypeError" in _one_line_error(alone, lambda: _read_all(alone))

    meta = mcap / "metadata.yaml"
    text = meta.read_text()
    assert "nanoseconds: " in text and f"type: {IMAGE}" in text
    meta.write_text(text.replace("nanoseconds: ", "nanoseconds: x", 1))
    assert "not a readable bag: corrupt file" in _one_line_error(mcap, lambda: _read_all(mcap))
    meta.write_text(text.replace(f"type: {IMAGE}", "type: ''"))
    msg = _one_line_error(mcap, lambda: _read_all(mcap))
    assert msg == f"{mcap}: not a readable bag: a connection without a topic or type"

    ros1 = _image_bag(tmp_path / "r", "ros1")
    data = bytearray(ros1.read_bytes())
    # after the magic line (13 bytes): the bag header record's header length (4), its first field's
    # length (4), then the field's name, "op"
    assert data[:13] == b"#ROSBAG V2.0\n" and data[21:24] == b"op="
    data[21] = 0xFF  # not UTF-8
    ros1.write_bytes(bytes(data))
    assert "UnicodeDecodeError" in _one_line_error(ros1, lambda: _read_all(ros1))
