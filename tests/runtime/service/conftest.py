"""The ROS 2 side of the service tests: a ROS 2 peer written from RMW_ZENOH.md alone, and the stack.

The peer (:class:`RosPeer`) builds its own data keys, liveliness tokens, attachments and CDR (rosbags
with the ``.msg`` files of runtime/ros2/msg read from disk): nothing of sonar_proposals.runtime.ros2.
Tests get this module's names through the ``ros`` fixture (``ros.RosPeer``, ``ros.IMAGE_T``, ...).
"""

from __future__ import annotations

import math
import os
import struct
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from sonar_proposals.protocol import ProposalSet, Status
from sonar_proposals.protocol.session import DEFAULT_CONNECT_RETRY, make_config

DAEMON = "sonar_proposals.runtime.service"
MSG_DIR = Path(__file__).resolve().parents[3] / "runtime" / "ros2" / "msg"
IMAGE_T = "sensor_msgs/msg/Image"
SONAR_T = "marine_acoustic_msgs/msg/ProjectedSonarImage"
DET_T = "vision_msgs/msg/Detection2DArray"
HASHES = {  # RMW_ZENOH.md's table
    IMAGE_T: "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
    DET_T: "RIHS01_214274120007f4a683866481336b70310268cfa107aebe9d594a6acf75bda968",
    SONAR_T: "RIHS01_e9d0b934ee8332c9f79e04c361de0793c165b2dee14f2c0d25c3227cd50d46f1",
}
# Captured from a real Jazzy talker (RMW_ZENOH.md)
TALKER_TOKEN = (
    "@ros2_lv/87/78cf7f7f723020cd89f943acf3eb2710/0/11/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
    "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,"
)
TALKER_ATTACHMENT = "0300000000000000dca5f02d39ace8181031b1bb10e2fda68e3b7018e216540748"


# ----------------------------------------------------------------------------- the ROS peer


def typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    for path in sorted(MSG_DIR.glob("*/*.msg")):
        store.register(get_types_from_msg(path.read_text(), f"{path.parent.name}/msg/{path.stem}"))
    return store


def dds(typename: str) -> str:
    pkg, _, name = typename.split("/")
    return f"{pkg}::msg::dds_::{name}_"


def gid(token: str) -> bytes:
    import xxhash

    return xxhash.xxh3_128_digest(token.encode())[::-1]


def make_attachment(seq: int, ts: int, gid: bytes) -> bytes:
    return struct.pack("<qqB", seq, ts, 16) + gid


class RosPeer:
    """A hand-written rmw_zenoh node "fls_driver" on a client session: publishes one sonar topic,
    subscribes to one Detection2DArray topic (raw samples and attachments kept)."""

    def __init__(self, session, domain: int, topic: str, typename: str, out_topic: str):
        self.session, self.domain, self.typename, self.store = session, domain, typename, typestore()
        zid = str(session.info.zid())
        head = f"@ros2_lv/{domain}/{zid}/900"
        self.node_token = f"{head}/900/NN/%/%/fls_driver"
        self.pub_token = (
            f"{head}/901/MP/%/%/fls_driver/{topic.replace('/', '%')}/{dds(typename)}/{HASHES[typename]}/"
            "2::,5:,:,:,,"
        )
        sub_token = (
            f"{head}/902/MS/%/%/fls_driver/{out_topic.replace('/', '%')}/{dds(DET_T)}/{HASHES[DET_T]}/"
            "::,10:,:,:,,"
        )
        self.key = f"{domain}/{topic.strip('/')}/{dds(typename)}/{HASHES[typename]}"
        self.out_key = f"{domain}/{out_topic.strip('/')}/{dds(DET_T)}/{HASHES[DET_T]}"
        self.gid, self.seq = gid(self.pub_token), 0
        self.samples: list[tuple[str, bytes, bytes | None]] = []
        self.lock = threading.Lock()
        lv = session.liveliness()
        self.tokens = [lv.declare_token(t) for t in (self.node_token, self.pub_token, sub_token)]
        self.sub = session.declare_subscriber(self.out_key, self._on_detections)

    def _on_detections(self, sample) -> None:
        att = None if sample.attachment is None else sample.attachment.to_bytes()
        with self.lock:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes(), att))

    def header(self, sec: int, nanosec: int, frame_id: str = "sonar_link"):
        t = self.store.types
        stamp = t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
        return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def image_cdr(self, image: np.ndarray, encoding: str, sec: int, nanosec: int = 0) -> bytes:
        h, w = image.shape[:2]
        data = np.ascontiguousarray(image).reshape(-1).view(np.uint8)
        msg = self.store.types[IMAGE_T](
            header=self.header(sec, nanosec),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=data.size // h,
            data=data,
        )
        return bytes(self.store.serialize_cdr(msg, IMAGE_T))

    def sonar_cdr(self, samples: np.ndarray, bearings_deg: np.ndarray, ranges: np.ndarray, sec: int) -> bytes:
        t = self.store.types
        vec = t["geometry_msgs/msg/Vector3"]
        b = np.radians(bearings_deg)  # z forward, x up, y starboard: bearing atan2(y, z)
        dirs = [vec(x=0.0, y=float(math.sin(a)), z=float(math.cos(a))) for a in b]
        msg = t[SONAR_T](
            header=self.header(sec, 0),
            ping_info=t["marine_acoustic_msgs/msg/PingInfo"](
                frequency=1.2e6,
                sound_speed=1500.0,
                tx_beamwidths=np.zeros(0, np.float32),
                rx_beamwidths=np.zeros(0, np.float32),
            ),
            beam_directions=dirs,
            ranges=ranges.astype(np.float32),
            image=t["marine_acoustic_msgs/msg/SonarImageData"](
                is_bigendian=False, dtype=0, beam_count=samples.shape[1], data=samples.reshape(-1)
            ),
        )
        return bytes(self.store.serialize_cdr(msg, SONAR_T))

    def put(self, payload: bytes, key: str | None = None, attachment: bytes | None | bool = True) -> None:
        if attachment is True:
            self.seq += 1
            attachment = make_attachment(self.seq, time.time_ns(), self.gid)
        kw = {} if attachment is None else {"attachment": attachment}
        self.session.put(key or self.key, payload, **kw)

    def detections(self) -> list[tuple[object, bytes | None]]:
        with self.lock:
            got = list(self.samples)
        return [(self.store.deserialize_cdr(p, DET_T), a) for _, p, a in got]

    def close(self) -> None:
        self.sub.undeclare()
        for t in self.tokens:
            t.undeclare()


def service_tokens(session, domain: int, node: str, timeout: float = 20.0) -> dict[str, str]:
    """The service's node, subscriber and publisher tokens (by liveliness query), keyed NN / MS / MP."""
    deadline = time.monotonic() + timeout
    while True:
        found = {}
        for r in session.liveliness().get(f"@ros2_lv/{domain}/**"):
            if r.ok is not None:
                parts = str(r.ok.key_expr).split("/")
                if len(parts) > 8 and parts[8] == node:
                    found[parts[5]] = str(r.ok.key_expr)
        if len(found) == 3 or time.monotonic() > deadline:
            return found
        time.sleep(0.1)  # a liveliness query can come back empty while a session is joining


# ----------------------------------------------------------------------------- the stack


def wait(cond, timeout: float, what: str, poke=None):
    deadline = time.monotonic() + timeout
    while True:
        v = cond()
        if v:
            return v
        assert time.monotonic() < deadline, f"timed out after {timeout} s waiting for {what}"
        if poke is not None:
            poke()
        time.sleep(0.1)


class Daemon:
    def __init__(self, spawn, endpoint, session, service_id, flags, env=None):
        from sonar_proposals.protocol import ProposalSubscriber, StatusSubscriber

        self.statuses: list[Status] = []
        self.psets: list[ProposalSet] = []
        self.subs = [
            StatusSubscriber(session, service_id, callback=self.statuses.append),
            ProposalSubscriber(session, callback=self.psets.append),
        ]
        args = [sys.executable, "-m", DAEMON, "-m", "client", "-e", endpoint, "--no-multicast-scouting"]
        args += ["--service-id", service_id, "--status-period", "0.2", "--log-format", "json", "--ros2"]
        old = {k: os.environ.get(k) for k in (env or {})}
        os.environ.update(env or {})
        try:
            self.proc = spawn(args + flags, service_id)
        finally:
            for k, v in old.items():
                if v is None:
                    os.environ.pop(k)
                else:
                    os.environ[k] = v
        spawn.wait_for(lambda: self.statuses or not self.proc.alive(), 60, "the daemon's first Status")
        assert self.proc.alive(), self.proc.err()

    def idle_status(self, timeout: float = 30.0) -> Status:
        """Two Status in a row, published after this call, with every frame received accounted for."""
        start = len(self.statuses)

        def idle():
            s = self.statuses[start:][-2:]
            ok = (
                len(s) == 2
                and s[0].frames_in == s[1].frames_in == s[1].processed + s[1].dropped + s[1].rejected
            )
            return ok and s[1]

        return wait(idle, timeout, "an idle Status")

    def pset_at(self, sonar: str, stamp_ns: int) -> ProposalSet | None:
        return next((p for p in list(self.psets) if p.sonar_id == sonar and p.stamp_ns == stamp_ns), None)

    def close(self) -> None:
        for s in self.subs:
            s.close()


@pytest.fixture(scope="module")
def ros_stack(svc_module_spawn):
    import zenoh

    sp = svc_module_spawn
    port = sp.free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    sp.router(port)
    conf = make_config(
        connect_retry=DEFAULT_CONNECT_RETRY, mode="client", connect=[endpoint], no_multicast_scouting=True
    )
    session = zenoh.open(conf)
    yield sp, endpoint, session
    session.close()


@pytest.fixture(scope="module")
def image_daemon(ros_stack):
    sp, endpoint, session = ros_stack
    from sonar_proposals.runtime.replay import synth_config
    from sonar_proposals.runtime.synth import synth_frame

    sf = synth_frame(7, synth_config(192, 240))
    flags = ["--ros-geometry", f"{sf.apex_x},{sf.apex_y},{sf.metres_per_pixel}"]  # the synth frames' fan
    d = Daemon(sp, endpoint, session, "ros-img", flags, env={"ROS_DOMAIN_ID": "7"})
    peer = RosPeer(session, 7, "/sonar/image", IMAGE_T, "/sonar/detections")
    yield d, peer, session
    peer.close()
    d.close()


def check_against_native(msg, att, pset: ProposalSet, header_ns: int, gid: bytes) -> None:
    """One Detection2DArray against the native ProposalSet of the same frame."""
    assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == header_ns == pset.stamp_ns
    assert msg.header.frame_id == "sonar_link"
    assert len(att) == 33 and att[16] == 0x10 and att[17:] == gid
    dets = msg.detections
    assert len(dets) == len(pset) > 0
    b = pset.boxes.astype(np.float64)
    got = np.array(
        [[d.bbox.center.position.x, d.bbox.center.position.y, d.bbox.size_x, d.bbox.size_y] for d in dets]
    )
    want = np.stack(
        [(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2, b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]], 1
    )
    np.testing.assert_array_equal(got, want)
    scores = [d.results[0].hypothesis.score for d in dets]
    np.testing.assert_array_equal(scores, pset.scores.astype(np.float64))
    assert scores == sorted(scores, reverse=True)
    assert {d.results[0].hypothesis.class_id for d in dets} == {"object"}
    assert all(d.header.stamp.sec == msg.header.stamp.sec and d.bbox.center.theta == 0.0 for d in dets)
    assert pset.range_m is not None and (pset.range_m > 0).all()
    for d, r, g in zip(dets, pset.range_m, pset.bearing_deg):
        p, a = d.results[0].pose.pose.position, math.radians(float(g))
        want = (float(r) * math.cos(a), -float(r) * math.sin(a), 0.0)
        assert (p.x, p.y, p.z) == pytest.approx(want, rel=1e-12, abs=1e-12)
        assert not d.results[0].pose.covariance.any()


@pytest.fixture(scope="session")
def ros() -> SimpleNamespace:
    """This module's peer, stack helpers and constants, for the ROS tests."""
    return SimpleNamespace(**{k: v for k, v in globals().items() if not k.startswith("__")})
