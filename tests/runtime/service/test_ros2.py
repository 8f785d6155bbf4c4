"""``sonar-proposald --ros2`` as a real process, fed and read by a ROS 2 peer written from RMW_ZENOH.md alone.

The peer (:class:`RosPeer`) builds its own data keys, liveliness tokens, attachments and CDR (rosbags
with the ``.msg`` files of runtime/ros2/msg read from disk): nothing of sonar_proposals.runtime.ros2.
It talks to the service through a Zenoh router on 127.0.0.1, finds the service's tokens by liveliness
query, and checks each Detection2DArray against the native ProposalSet of the same frame.
"""

from __future__ import annotations

import math
import os
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from sonar_proposals.protocol import ProposalSet, Status
from sonar_proposals.protocol.session import DEFAULT_CONNECT_RETRY, make_config
from sonar_proposals.runtime.errors import ConfigError
from sonar_proposals.runtime.service.config import ROS_INPUT_TYPES, ServiceConfig, parse_config
from sonar_proposals.runtime.service.ros import INPUT_TYPES, RosOptions, sonar_id_of_topic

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


def _store():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    for path in sorted(MSG_DIR.glob("*/*.msg")):
        store.register(get_types_from_msg(path.read_text(), f"{path.parent.name}/msg/{path.stem}"))
    return store


def _dds(typename: str) -> str:
    pkg, _, name = typename.split("/")
    return f"{pkg}::msg::dds_::{name}_"


def _gid(token: str) -> bytes:
    import xxhash

    return xxhash.xxh3_128_digest(token.encode())[::-1]


def _attachment(seq: int, ts: int, gid: bytes) -> bytes:
    return struct.pack("<qqB", seq, ts, 16) + gid


class RosPeer:
    """A hand-written rmw_zenoh node "fls_driver" on a client session: publishes one sonar topic,
    subscribes to one Detection2DArray topic (raw samples and attachments kept)."""

    def __init__(self, session, domain: int, topic: str, typename: str, out_topic: str):
        self.session, self.domain, self.typename, self.store = session, domain, typename, _store()
        zid = str(session.info.zid())
        head = f"@ros2_lv/{domain}/{zid}/900"
        self.node_token = f"{head}/900/NN/%/%/fls_driver"
        self.pub_token = (
            f"{head}/901/MP/%/%/fls_driver/{topic.replace('/', '%')}/{_dds(typename)}/{HASHES[typename]}/"
            "2::,5:,:,:,,"
        )
        sub_token = (
            f"{head}/902/MS/%/%/fls_driver/{out_topic.replace('/', '%')}/{_dds(DET_T)}/{HASHES[DET_T]}/"
            "::,10:,:,:,,"
        )
        self.key = f"{domain}/{topic.strip('/')}/{_dds(typename)}/{HASHES[typename]}"
        self.out_key = f"{domain}/{out_topic.strip('/')}/{_dds(DET_T)}/{HASHES[DET_T]}"
        self.gid, self.seq = _gid(self.pub_token), 0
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
            attachment = _attachment(self.seq, time.time_ns(), self.gid)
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


def _wait(cond, timeout: float, what: str, poke=None):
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

        return _wait(idle, timeout, "an idle Status")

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


def _check_against_native(msg, att, pset: ProposalSet, header_ns: int, gid: bytes) -> None:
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


# ----------------------------------------------------------------------------- tests without processes


def test_peer_helpers_reproduce_the_captured_vectors():
    att = bytes.fromhex(TALKER_ATTACHMENT)
    assert _gid(TALKER_TOKEN).hex() == "31b1bb10e2fda68e3b7018e216540748"
    assert _attachment(3, struct.unpack_from("<q", att, 8)[0], _gid(TALKER_TOKEN)) == att
    store = _store()
    assert {t: store.hash_rihs01(t) for t in HASHES} == HASHES


def test_ros_flags_map_one_to_one(monkeypatch):
    cfg = parse_config(
        "--ros2 --ros-domain 9 --ros-input /auv/fls --ros-input-type projected --ros-output /auv/props "
        "--ros-node fls_props --ros-namespace /auv --ros-sonar-id oculus --ros-geometry 100,200,0.05".split()
    )
    assert (cfg.ros2, cfg.ros_domain, cfg.ros_input, cfg.ros_input_type) == (True, 9, "/auv/fls", "projected")
    assert (cfg.ros_output, cfg.ros_node, cfg.ros_namespace, cfg.ros_sonar_id) == (
        "/auv/props",
        "fls_props",
        "/auv",
        "oculus",
    )
    assert cfg.ros_geometry.apex_y == 200.0
    opts = RosOptions.from_config(cfg)
    assert (opts.domain, opts.input_type, opts.sonar_id) == (9, SONAR_T, "oculus")
    assert set(INPUT_TYPES) == set(ROS_INPUT_TYPES)
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    d = RosOptions.from_config(parse_config(["--ros2"]))
    assert (d.domain, d.input_topic, d.output_topic, d.sonar_id) == (
        42,
        "/sonar/image",
        "/sonar/detections",
        "sonar.image",
    )
    assert d.node == "sonar_proposald" and d.input_type == IMAGE_T and d.geometry is None
    monkeypatch.setenv("ROS_DOMAIN_ID", "x")
    with pytest.raises(ConfigError, match="ROS_DOMAIN_ID"):
        RosOptions.from_config(parse_config(["--ros2"]))


def test_sonar_id_of_topic():
    assert sonar_id_of_topic("/sonar/image") == "sonar.image"
    assert sonar_id_of_topic("/fls") == "fls"


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("ros_input", "sonar/image", "absolute"),
        ("ros_output", "/a//b", "bad part"),
        ("ros_node", "9lives", "node name"),
        ("ros_namespace", "auv", "namespace"),
        ("ros_input_type", "polar", "ros_input_type"),
        ("ros_domain", 300, "ros_domain"),
        ("ros_sonar_id", "a/b", "ros_sonar_id"),
    ],
)
def test_bad_ros_config_in_code(field, value, match):
    with pytest.raises(ConfigError, match=match):
        ServiceConfig(**{field: value})


@pytest.mark.parametrize(
    "flags, match",
    [
        ("--ros-domain 233", "--ros-domain"),
        ("--ros-input image", "--ros-input"),
        ("--ros-input-type polar", "--ros-input-type"),
        ("--ros-node a-b", "--ros-node"),
    ],
)
def test_bad_ros_flags_exit_2(flags, match, capsys):
    with pytest.raises(SystemExit) as exc:
        parse_config(["--ros2", *flags.split()])
    assert exc.value.code == 2 and match in capsys.readouterr().err


def test_bad_ros_domain_env_is_one_line_exit_2():
    env = dict(os.environ, ROS_DOMAIN_ID="seven")
    r = subprocess.run(
        [sys.executable, "-m", DAEMON, "--ros2"], env=env, capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "sonar-proposald: error: ROS_DOMAIN_ID must be an integer 0..232, got 'seven'"
    ]


# ----------------------------------------------------------------------------- end to end


@pytest.mark.zenoh
@pytest.mark.timeout(240)
def test_image_frames_answered_as_detection2darray(image_daemon):
    from sonar_proposals.runtime.replay import synth_config
    from sonar_proposals.runtime.synth import synth_frame

    daemon, peer, session = image_daemon
    sf = synth_frame(7, synth_config(192, 240))
    tokens = service_tokens(session, 7, "sonar_proposald")
    assert set(tokens) == {"NN", "MS", "MP"}, tokens
    nn, ms, mp = (tokens[k].split("/") for k in ("NN", "MS", "MP"))
    assert nn[1:3] == ms[1:3] == mp[1:3] and nn[3] == nn[4] == ms[3] == mp[3]  # domain, zid, node id
    assert nn[5:] == ["NN", "%", "%", "sonar_proposald"]
    assert ms[5:] == [
        "MS",
        "%",
        "%",
        "sonar_proposald",
        "%sonar%image",
        _dds(IMAGE_T),
        HASHES[IMAGE_T],
        "2::,5:,:,:,,",
    ]
    assert mp[5:] == [
        "MP",
        "%",
        "%",
        "sonar_proposald",
        "%sonar%detections",
        _dds(DET_T),
        HASHES[DET_T],
        "::,10:,:,:,,",
    ]
    gid = _gid(tokens["MP"])

    image = sf.image
    frames = {  # stamp (s) -> (payload, key); mono8, mono16, 32FC1, and a Humble publisher's key
        101: (peer.image_cdr(image, "mono8", 101, 5), peer.key),
        102: (peer.image_cdr(image.astype(np.uint16) * 257, "mono16", 102, 5), peer.key),
        103: (peer.image_cdr(image.astype(np.float32) / 255, "32FC1", 103, 5), peer.key),
        104: (peer.image_cdr(image, "mono8", 104, 5), peer.key.rsplit("/", 1)[0] + "/TypeHashNotSupported"),
    }
    for sec, (payload, key) in frames.items():
        stamp = sec * 10**9 + 5

        def answered(stamp=stamp):
            return daemon.pset_at("sonar.image", stamp) and any(
                m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == stamp for m, _ in peer.detections()
            )

        _wait(
            answered, 60, f"the answers to the frame at {sec} s", poke=lambda p=payload, k=key: peer.put(p, k)
        )
        msg, att = next(
            (m, a)
            for m, a in peer.detections()
            if m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == stamp
        )
        _check_against_native(msg, att, daemon.pset_at("sonar.image", stamp), stamp, gid)
        # --ros-geometry: range and bearing of the box centre (cx, cy), as PROTOCOL.md defines them
        pset, c = daemon.pset_at("sonar.image", stamp), msg.detections[0].bbox.center.position
        dx, dy = (c.x - sf.apex_x) * sf.metres_per_pixel, (sf.apex_y - c.y) * sf.metres_per_pixel
        assert float(pset.range_m[0]) == pytest.approx(math.hypot(dx, dy), rel=1e-5)
        assert float(pset.bearing_deg[0]) == pytest.approx(math.degrees(math.atan2(dx, dy)), abs=1e-4)
    seqs = [struct.unpack_from("<q", a)[0] for _, a in peer.detections()]
    assert seqs == list(range(1, len(seqs) + 1))
    st = daemon.idle_status()
    assert st.frames_in >= len(frames) and st.processed >= len(frames) and st.rejected == 0
    # seq counts the ROS frames accepted from 0 (some replaced in their slot by a newer one: dropped)
    seqs = [p.seq for p in daemon.psets if p.sonar_id == "sonar.image"]
    assert seqs == sorted(set(seqs)) and seqs[-1] == st.frames_in - 1 and len(seqs) == st.processed


@pytest.mark.zenoh
@pytest.mark.timeout(180)
def test_bad_ros_input_is_counted_with_its_reason(image_daemon):
    from sonar_proposals.runtime.replay import synth_config
    from sonar_proposals.runtime.synth import synth_frame

    daemon, peer, _ = image_daemon
    service_tokens(peer.session, 7, "sonar_proposald")
    image = synth_frame(8, synth_config(192, 240)).image
    good = peer.image_cdr(image, "mono8", 300)
    _wait(
        lambda: daemon.pset_at("sonar.image", 300 * 10**9), 60, "a first frame", poke=lambda: peer.put(good)
    )
    rgb = peer.image_cdr(np.repeat(image[:, :, None], 3, 2), "rgb8", 301)
    nan = image.astype(np.float32) / 255
    nan[5, 7] = np.nan
    nan_cdr = peer.image_cdr(nan, "32FC1", 303)
    cases = [
        (lambda: peer.put(rgb), "unsupported encoding 'rgb8'"),
        (lambda: peer.put(nan_cdr), "NaN"),
        (lambda: peer.put(good[:60]), "truncated or malformed CDR (60 bytes)"),
        (lambda: peer.put(good, attachment=None), "sample has no attachment"),
        (lambda: peer.put(good, attachment=b"\x00" * 20), "sample attachment is 20 bytes, expected 33"),
        (
            lambda: peer.put(good, key=peer.key.rsplit("/", 1)[0] + "/RIHS01_" + "0" * 64),
            "type hash 'RIHS01_000",
        ),
    ]
    for send, reason in cases:
        before = daemon.idle_status()
        send()

        def counted(before=before, reason=reason):
            s = daemon.statuses[-1]
            return (
                s.rejected == before.rejected + 1
                and s.frames_in == before.frames_in + 1
                and reason in s.last_error
            )

        _wait(counted, 20, f"a reject {reason!r}")
        assert daemon.proc.alive()
        assert daemon.statuses[-1].last_error.startswith("ROS /sonar/image: ")
    # a sender whose clock is not set (a stamp before the epoch): answered, the ROS header echoed as is
    early = peer.image_cdr(image, "mono8", -5)
    _wait(
        lambda: any(m.header.stamp.sec == -5 for m, _ in peer.detections()),
        30,
        "the answer to a frame stamped before the epoch",
        poke=lambda: peer.put(early),
    )
    err = daemon.proc.err()
    assert '"reason": "message"' in err and '"reason": "attachment"' in err and '"reason": "type_hash"' in err
    assert '"reason": "unusable"' in err
    # still serving
    again = peer.image_cdr(image, "mono8", 302)
    _wait(
        lambda: daemon.pset_at("sonar.image", 302 * 10**9),
        60,
        "a frame after the rejects",
        poke=lambda: peer.put(again),
    )


@pytest.mark.zenoh
@pytest.mark.timeout(240)
def test_projected_sonar_image_answered_with_range_and_bearing(ros_stack):
    sp, endpoint, session = ros_stack
    flags = "--ros-domain 9 --ros-namespace /auv --ros-node fls_props --ros-input /auv/fls --ros-input-type projected"
    flags += " --ros-output /auv/fls/proposals --ros-sonar-id oculus"
    daemon = Daemon(sp, endpoint, session, "ros-fan", flags.split())
    peer = RosPeer(session, 9, "/auv/fls", SONAR_T, "/auv/fls/proposals")
    try:
        tokens = service_tokens(session, 9, "fls_props")
        assert set(tokens) == {"NN", "MS", "MP"}, tokens
        assert tokens["NN"].endswith("/NN/%/%auv/fls_props")
        assert tokens["MS"].split("/")[9:12] == ["%auv%fls", _dds(SONAR_T), HASHES[SONAR_T]]
        assert tokens["MP"].split("/")[9:11] == ["%auv%fls%proposals", _dds(DET_T)]
        rng = np.random.default_rng(3)
        samples = (rng.random((200, 64)) * 60).astype(np.uint8)
        samples[80:95, 20:30] = 250  # a bright target
        bearings = np.linspace(-20.0, 20.0, 64)
        ranges = np.linspace(1.0, 20.0, 200)
        payload = peer.sonar_cdr(samples, bearings, ranges, 500)
        stamp = 500 * 10**9

        def answered():
            return daemon.pset_at("oculus", stamp) and any(
                m.header.stamp.sec == 500 for m, _ in peer.detections()
            )

        _wait(answered, 90, "the answer to a ProjectedSonarImage", poke=lambda: peer.put(payload))
        pset = daemon.pset_at("oculus", stamp)
        msg, att = next((m, a) for m, a in peer.detections() if m.header.stamp.sec == 500)
        _check_against_native(msg, att, pset, stamp, _gid(tokens["MP"]))
        assert (np.abs(pset.bearing_deg) <= 20.5).all() and (pset.range_m <= 20.1).all()
    finally:
        peer.close()
        daemon.close()
        assert daemon.proc.stop() == 0
    err = daemon.proc.err()
    assert '"ros_frames"' in err
    assert '"message": "ROS 2 frames counted"' in err  # the periodic ros status line (the first one)
