"""RosParticipant over real Zenoh: two peer sessions on 127.0.0.1, the other side written from RMW_ZENOH.md.

The "ROS side" here builds its own key strings and attachment bytes by hand and its own CDR with
rosbags; it finds the participant's node and endpoint tokens with a liveliness subscriber and query.
"""

from __future__ import annotations

import socket
import struct
import threading
import time

import numpy as np
import pytest
import xxhash
import zenoh
from rosbags.typesys import Stores, get_typestore
from sonar_proposals.runtime.errors import ConfigError
from sonar_proposals.runtime.ros2.detections import encode_detections
from sonar_proposals.runtime.ros2.messages import Header, decode_image
from sonar_proposals.runtime.ros2.msgtypes import typestore
from sonar_proposals.runtime.ros2.names import BEST_EFFORT, TRANSIENT_LOCAL, Qos
from sonar_proposals.runtime.ros2.node import Received, RosParticipant

pytestmark = pytest.mark.zenoh

DOMAIN = 5
IMAGE_HASH = "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
DET_HASH = "RIHS01_214274120007f4a683866481336b70310268cfa107aebe9d594a6acf75bda968"
IMAGE_KEY = f"{DOMAIN}/sonar/image/sensor_msgs::msg::dds_::Image_/{IMAGE_HASH}"
HUMBLE_IMAGE_KEY = f"{DOMAIN}/sonar/image/sensor_msgs::msg::dds_::Image_/TypeHashNotSupported"
DET_KEY = f"{DOMAIN}/sonar/proposals/vision_msgs::msg::dds_::Detection2DArray_/{DET_HASH}"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _session(listen: str | None = None, connect: str | None = None) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", f'["{listen}"]' if listen else "[]")
    conf.insert_json5("connect/endpoints", f'["{connect}"]' if connect else "[]")
    return zenoh.open(conf)


def _wait(cond, timeout: float, what: str, poke=None):
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, f"timed out after {timeout} s waiting for {what}"
        if poke is not None:
            poke()
        time.sleep(0.05)


@pytest.fixture
def sessions():
    port = _free_port()
    ours = _session(listen=f"tcp/127.0.0.1:{port}")
    ros = _session(connect=f"tcp/127.0.0.1:{port}")
    yield ours, ros
    ros.close()
    ours.close()


def _ros_image_cdr(value: int) -> bytes:
    """The ROS side's Image payload, with rosbags' stock Jazzy typestore."""
    store = get_typestore(Stores.ROS2_JAZZY)
    t = store.types
    msg = t["sensor_msgs/msg/Image"](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=3, nanosec=4), frame_id="fls"
        ),
        height=2,
        width=2,
        encoding="mono8",
        is_bigendian=0,
        step=2,
        data=np.full(4, value, np.uint8),
    )
    return bytes(store.serialize_cdr(msg, "sensor_msgs/msg/Image"))


def test_loopback_with_a_hand_written_ros_side(sessions):
    ours, ros = sessions
    zid = str(ours.info.zid())
    tokens: dict[str, str] = {}
    lock = threading.Lock()

    def on_token(sample):
        with lock:
            tokens[str(sample.key_expr)] = "PUT" if sample.kind == zenoh.SampleKind.PUT else "DELETE"

    watcher = ros.liveliness().declare_subscriber(f"@ros2_lv/{DOMAIN}/**", on_token, history=True)
    received: list[Received] = []

    def on_image(r: Received) -> None:
        with lock:
            received.append(r)

    node = RosParticipant(ours, "proposald", domain=DOMAIN)
    sub = node.subscriber(
        "/sonar/image", "sensor_msgs/msg/Image", on_image, Qos(reliability=BEST_EFFORT, depth=5)
    )
    pub = node.publisher("/sonar/proposals", "vision_msgs/msg/Detection2DArray")

    # the tokens, written by hand from RMW_ZENOH.md
    n = node.node_id
    node_tok = f"@ros2_lv/{DOMAIN}/{zid}/{n}/{n}/NN/%/%/proposald"
    sub_tok = (
        f"@ros2_lv/{DOMAIN}/{zid}/{n}/{n + 1}/MS/%/%/proposald/%sonar%image/sensor_msgs::msg::dds_::Image_/"
        f"{IMAGE_HASH}/2::,5:,:,:,,"
    )
    pub_tok = (
        f"@ros2_lv/{DOMAIN}/{zid}/{n}/{n + 2}/MP/%/%/proposald/%sonar%proposals/"
        f"vision_msgs::msg::dds_::Detection2DArray_/{DET_HASH}/::,10:,:,:,,"
    )
    assert (node.token, sub.token, pub.token) == (node_tok, sub_tok, pub_tok)
    _wait(
        lambda: all(tokens.get(t) == "PUT" for t in (node_tok, sub_tok, pub_tok)), 10, f"tokens, got {tokens}"
    )

    found: set[str] = set()
    for _ in range(50):  # a liveliness query can come back empty while a session is joining
        found = {str(r.ok.key_expr) for r in ros.liveliness().get(f"@ros2_lv/{DOMAIN}/{zid}/**") if r.ok}
        if len(found) == 3:
            break
        time.sleep(0.1)
    assert found == {node_tok, sub_tok, pub_tok}

    # ROS -> us: a Jazzy publisher, a Humble one, one without and one with a short attachment
    ros_pub_tok = (
        f"@ros2_lv/{DOMAIN}/0123456789abcdef/0/7/MP/%/%/fls_driver/%sonar%image/sensor_msgs::msg::dds_::Image_/"
        f"{IMAGE_HASH}/2::,5:,:,:,,"
    )
    ros_gid = xxhash.xxh3_128_digest(ros_pub_tok.encode())[::-1]
    jazzy = ros.declare_publisher(IMAGE_KEY)
    seq = 0

    def poke_jazzy():
        nonlocal seq
        seq += 1
        jazzy.put(_ros_image_cdr(7), attachment=struct.pack("<qqB", seq, 1_000 + seq, 16) + ros_gid)

    _wait(lambda: received, 10, "the first image", poke=poke_jazzy)
    first = received[0]
    assert first.error is None and first.key == IMAGE_KEY and first.type_hash == IMAGE_HASH
    assert (
        first.attachment.gid == ros_gid and first.attachment.timestamp_ns == 1_000 + first.attachment.sequence
    )
    img = decode_image(first.payload)
    assert img.header == Header(3, 4, "fls") and img.image.tolist() == [[7, 7], [7, 7]]

    count = len(received)
    ros.put(HUMBLE_IMAGE_KEY, _ros_image_cdr(9), attachment=struct.pack("<qqB", 1, 5, 16) + ros_gid)
    ros.put(IMAGE_KEY, _ros_image_cdr(1))
    ros.put(IMAGE_KEY, _ros_image_cdr(2), attachment=b"\x01" * 10)
    _wait(lambda: len(received) >= count + 3, 10, "three more samples")
    humble, bare, short = received[count : count + 3]
    assert humble.type_hash == "TypeHashNotSupported" and humble.error is None
    assert decode_image(humble.payload).image.tolist() == [[9, 9], [9, 9]]
    assert bare.attachment is None and "no attachment" in str(bare.error)
    assert short.attachment is None and "10 bytes, expected 33" in str(short.error)

    # us -> ROS: the data key and the attachment, checked byte by byte
    samples = []
    ros_sub = ros.declare_subscriber(DET_KEY, lambda s: samples.append((s.payload.to_bytes(), s.attachment)))
    header = Header(3, 4, "fls")
    before = time.time_ns()
    sent = []
    _wait(
        lambda: len(samples) >= 2,
        10,
        "detections",
        poke=lambda: sent.append(pub.put(encode_detections(header, [[1, 2, 5, 10]], [0.75], [4.0], [0.0]))),
    )
    gid = xxhash.xxh3_128_digest(pub_tok.encode())[::-1]
    raw_att = [a.to_bytes() for _, a in samples]
    seqs = [struct.unpack_from("<q", a)[0] for a in raw_att]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))) and seqs[0] >= 1
    for a in raw_att:
        assert len(a) == 33 and a[16] == 0x10 and a[17:] == gid
        assert before <= struct.unpack_from("<q", a, 8)[0] <= time.time_ns()
    assert [a.sequence for a in sent] == list(range(1, len(sent) + 1))
    msg = typestore().deserialize_cdr(samples[0][0], "vision_msgs/msg/Detection2DArray")
    det = msg.detections[0]
    assert msg.header.frame_id == "fls" and det.results[0].hypothesis.score == 0.75
    assert (det.bbox.center.position.x, det.bbox.size_y) == (3.0, 8.0)
    assert det.results[0].pose.pose.position.x == pytest.approx(4.0)

    # closing takes every token away
    node.close()
    node.close()
    _wait(lambda: all(tokens.get(t) == "DELETE" for t in (node_tok, sub_tok, pub_tok)), 10, "tokens gone")
    with pytest.raises(ConfigError, match="closed"):
        pub.put(b"\x00\x01\x00\x00")
    with pytest.raises(ConfigError, match="is closed"):
        node.publisher("/sonar/other", "sensor_msgs/msg/Image")
    ros_sub.undeclare()
    watcher.undeclare()
    jazzy.undeclare()


def test_participant_refuses_bad_settings(sessions):
    ours, _ = sessions
    with pytest.raises(ConfigError, match="ROS node name"):
        RosParticipant(ours, "bad-name", domain=0)
    with pytest.raises(ConfigError, match="ROS namespace"):
        RosParticipant(ours, "n", namespace="auv", domain=0)
    with RosParticipant(ours, "n", namespace="/auv", domain=0) as node:
        assert node.token.endswith("/NN/%/%auv/n")
        with pytest.raises(ConfigError, match="TRANSIENT_LOCAL"):
            node.publisher("/t", "sensor_msgs/msg/Image", Qos(durability=TRANSIENT_LOCAL))
        with pytest.raises(ConfigError, match="no RIHS01 hash known"):
            node.publisher("/t", "geometry_msgs/msg/Pose")
        with pytest.raises(ConfigError, match="ROS topic"):
            node.subscriber("t", "sensor_msgs/msg/Image", lambda r: None)
        pose = node.publisher("/t", "geometry_msgs/msg/Pose", type_hash="RIHS01_" + "0" * 64)
        assert pose.key == "0/t/geometry_msgs::msg::dds_::Pose_/RIHS01_" + "0" * 64
