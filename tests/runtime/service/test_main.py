"""sonar-proposald as a real process, with real Zenoh sessions over tcp on 127.0.0.1 (no mocks).

Most tests share one stack (module scope): a Zenoh router process, the service in client mode, and
this test process's own client session (subscribers, and a publisher for hand-made frames).
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass

import numpy as np
import pytest
from sonar_proposals.protocol import (
    FanGeometry,
    Frame,
    ProposalSet,
    Status,
    encode_frame,
    frame_key,
)
from sonar_proposals.protocol.session import DEFAULT_CONNECT_RETRY, make_config

SERVICE = "svc-test"
DAEMON = "sonar_proposals.runtime.service"
REPLAY = "sonar_proposals.runtime.replay"
SIZE = (192, 240)  # width, height of the test frames: small, so the engine is quick


def zenoh_config(**kw):
    return make_config(connect_retry=DEFAULT_CONNECT_RETRY, **kw)


# ----------------------------------------------------------------------------- the stack


@dataclass
class Stack:
    spawn: object
    port: int
    endpoint: str
    router: object
    daemon: object
    session: object
    statuses: list
    psets: list

    def status(self) -> Status:
        return self.statuses[-1]

    def answers(self, sonar: str) -> dict[int, ProposalSet]:
        return {p.seq: p for p in list(self.psets) if p.sonar_id == sonar}

    def idle_status(self, timeout: float = 30.0) -> Status:
        """A Status with every frame received accounted for, twice in a row (nothing in flight), among the
        ones published after this call (the last ones already received may predate the latest frames)."""
        start = len(self.statuses)

        def idle():
            s = self.statuses[start:][-2:]
            return (
                len(s) == 2
                and s[0].frames_in == s[1].frames_in == s[1].processed + s[1].dropped + s[1].rejected
                and s[0].processed == s[1].processed
                and s[1]
            )

        return self.spawn.wait_for(idle, timeout, "an idle Status")


def _rss_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))


def _synth_geometry() -> tuple[np.ndarray, FanGeometry]:
    from sonar_proposals.runtime.replay import synth_config
    from sonar_proposals.runtime.synth import synth_frame

    sf = synth_frame(123, synth_config(*SIZE))
    return sf.image, FanGeometry(sf.apex_x, sf.apex_y, sf.metres_per_pixel)


@pytest.fixture(scope="module")
def stack(svc_module_spawn):
    import zenoh
    from sonar_proposals.protocol import ProposalSubscriber, StatusSubscriber

    sp = svc_module_spawn
    port = sp.free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = sp.router(port)
    session = zenoh.open(zenoh_config(mode="client", connect=[endpoint], no_multicast_scouting=True))
    statuses: list[Status] = []
    psets: list[ProposalSet] = []
    subs = [
        StatusSubscriber(session, SERVICE, callback=statuses.append),
        ProposalSubscriber(session, callback=psets.append),
    ]
    flags = f"-m client -e {endpoint} --no-multicast-scouting --service-id {SERVICE}"
    daemon = sp.python(
        DAEMON, *flags.split(), *"--status-period 0.2 --log-format json".split(), name="daemon"
    )
    sp.wait_for(lambda: statuses or not daemon.alive(), 45, "the daemon's first Status")
    assert daemon.alive(), daemon.err()
    st = Stack(sp, port, endpoint, router, daemon, session, statuses, psets)
    yield st
    for s in subs:
        s.close()
    session.close()


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_replay_process_frames_are_answered(stack):
    from sonar_proposals.runtime.replay import synth_config
    from sonar_proposals.runtime.synth import synth_frame

    flags = f"--synthetic 6 --size {SIZE[0]}x{SIZE[1]} --rate 4 --sonar fls1 -m client -e {stack.endpoint}"
    replay = stack.spawn.python(
        REPLAY, *flags.split(), *"--no-multicast-scouting --wait-subscriber 20".split(), name="replay"
    )
    assert replay.wait(50) == 0, replay.err()
    assert "published 6 frames" in replay.out()
    got = stack.spawn.wait_for(
        lambda: 5 in stack.answers("fls1") and stack.answers("fls1"), 20, "seq 5 answered"
    )
    assert set(got) <= set(range(6)) and len(got) >= 4  # the last frame is always answered
    sf = synth_frame(0, synth_config(*SIZE))
    geom = FanGeometry(sf.apex_x, sf.apex_y, sf.metres_per_pixel)
    for p in got.values():
        n = len(p.scores)
        assert 0 < n <= 100 and p.boxes.shape == (n, 4) and p.model_id == stack.status().model_id != ""
        x1, y1, x2, y2 = p.boxes.T
        assert (x1 <= x2).all() and (y1 <= y2).all() and (x1 >= 0).all() and (y1 >= 0).all()
        assert (x2 <= SIZE[0]).all() and (y2 <= SIZE[1]).all()
        assert (np.diff(p.scores) <= 1e-6).all() and ((p.scores >= 0) & (p.scores <= 1)).all()  # ranked
        assert p.range_m is not None and p.bearing_deg is not None
        rng, bearing = geom.boxes_range_bearing(p.boxes)
        np.testing.assert_allclose(p.range_m, rng, rtol=1e-5)
        np.testing.assert_allclose(p.bearing_deg, bearing, atol=1e-4)
        assert p.processing_ns > 0 and abs(p.stamp_ns - time.time_ns()) < 120e9
    st = stack.idle_status()  # the Status of a moment after the last set was published
    assert st.processed >= len(got) and st.latency_p50_ms > 0 and st.uptime_s > 0


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_malformed_frames_are_rejected_and_service_goes_on(stack):
    import zenoh

    key = frame_key("bad")
    image, geom = _synth_geometry()
    good = encode_frame(Frame(7, time.time_ns(), "bad", image, geom))
    nan_image = image.astype(np.float32)
    nan_image[10, 10] = np.nan
    before = stack.idle_status().rejected
    # Blocking congestion control: each of these must arrive (with the default, a busy link drops puts;
    # CI once timed out waiting for the fourth reject).
    pub = stack.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    pub.put(b"garbage, not a frame")
    pub.put(good[:-10])  # valid header, pixel byte count mismatch
    pub.put(encode_frame(Frame(8, time.time_ns(), "other", image)))  # payload id differs from the key's
    time.sleep(0.3)
    pub.put(encode_frame(Frame(9, time.time_ns(), "bad", nan_image)))  # decodes; the engine refuses it
    st = stack.spawn.wait_for(
        lambda: stack.status().rejected >= before + 4 and stack.status(), 20, "4 more rejected frames"
    )
    assert "NaN" in st.last_error and stack.daemon.alive()
    pub.put(encode_frame(Frame(10, time.time_ns(), "bad", image)))  # a good frame, without geometry
    p = stack.spawn.wait_for(lambda: stack.answers("bad").get(10), 20, "the good frame after the bad ones")
    assert p.range_m is None and p.bearing_deg is None and len(p.scores) > 0
    pub.undeclare()
    err = stack.daemon.err()
    assert "sonar/bad/frame" in err and "pixel byte count mismatch" in err and '"event": "rejected"' in err


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_flood_latest_frame_wins(stack):
    import zenoh

    image = np.random.default_rng(0).integers(0, 255, (480, 320), dtype=np.uint8)  # 150 KiB each
    pub = stack.session.declare_publisher(
        frame_key("flood"), congestion_control=zenoh.CongestionControl.BLOCK
    )
    pub.put(encode_frame(Frame(0, time.time_ns(), "flood", image)))  # warm the engine on this size
    stack.spawn.wait_for(lambda: 0 in stack.answers("flood"), 20, "the warm-up frame")
    before = stack.idle_status()
    rss0 = _rss_kib(stack.daemon.pid)
    n = 1500
    for seq in range(1, n + 1):
        pub.put(encode_frame(Frame(seq, time.time_ns(), "flood", image)))
    stack.spawn.wait_for(lambda: n in stack.answers("flood"), 30, "the last flood frame answered")
    after = stack.idle_status()
    rss1 = _rss_kib(stack.daemon.pid)
    d = {f: getattr(after, f) - getattr(before, f) for f in ("frames_in", "processed", "dropped", "rejected")}
    print(f"flood of {n}: {d}, RSS {rss0 / 1024:.1f} -> {rss1 / 1024:.1f} MiB")
    assert d["frames_in"] == n and d["rejected"] == 0
    assert d["dropped"] > 0 and d["processed"] >= 1 and d["processed"] + d["dropped"] == n
    # Queued, the 1500 frames would hold 220 MiB. The allocator and Zenoh's buffers keep some memory after
    # the first flood (40-75 MiB measured, flat over further floods), well below that.
    assert rss1 - rss0 < 110 * 1024, "RSS grew by more than 110 MiB: frames are queuing"
    pub.undeclare()


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_router_restart_proposals_resume(stack):
    image, geom = _synth_geometry()
    pub = stack.session.declare_publisher(frame_key("link"))
    seq = iter(range(10**6))
    send = lambda: pub.put(encode_frame(Frame(next(seq), time.time_ns(), "link", image, geom)))  # noqa: E731
    stack.spawn.wait_for(lambda: stack.answers("link"), 20, "proposals before the restart", poke=send)
    stack.router.stop(signal.SIGKILL)
    time.sleep(1.0)
    lost_at = max(stack.answers("link"))
    stack.router = stack.spawn.router(stack.port)
    t_up = time.monotonic()
    stack.spawn.wait_for(
        lambda: max(stack.answers("link")) > lost_at + 1,
        30,
        "proposals after the restart",
        poke=lambda: (send(), time.sleep(0.05)),
    )
    recovery = time.monotonic() - t_up  # a figure (docs/SERVICE.md), not asserted: the wait above bounds it
    print(f"router restart: proposals resumed {recovery:.2f} s after the new router was up")
    assert stack.daemon.alive()
    pub.undeclare()


def _vm_kib(pid: int, field: str) -> int:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith(field + ":"))


@pytest.mark.zenoh
@pytest.mark.timeout(90)
def test_payload_over_the_limit_never_reaches_the_service(stack):
    import zenoh

    image, geom = _synth_geometry()
    pub = stack.session.declare_publisher(frame_key("huge"))
    seq = iter(range(10**6))

    def answered_now():  # send a good frame until one of those sent from now on is answered
        first = None

        def poke():
            nonlocal first
            s = next(seq)
            first = s if first is None else first
            pub.put(encode_frame(Frame(s, time.time_ns(), "huge", image, geom)))
            time.sleep(0.2)

        poke()
        return stack.spawn.wait_for(
            lambda: max(stack.answers("huge"), default=-1) >= first, 30, "", poke=poke
        )

    answered_now()  # the engine warmed up on this size: its memory is in VmHWM already
    before = stack.idle_status()
    pid = stack.daemon.pid
    hwm0, rss0 = _vm_kib(pid, "VmHWM"), _vm_kib(pid, "VmRSS")
    huge = bytes(256 * 1024 * 1024)  # 4x MAX_MESSAGE_BYTES
    stack.session.put(frame_key("huge"), huge, congestion_control=zenoh.CongestionControl.BLOCK)
    del huge
    answered_now()  # the link survived, and whatever came before it has been handled
    after = stack.idle_status()
    hwm1 = _vm_kib(pid, "VmHWM")
    print(
        f"256 MiB put: daemon VmHWM {hwm0 / 1024:.0f} -> {hwm1 / 1024:.0f} MiB (VmRSS was {rss0 / 1024:.0f})"
    )
    assert after.rejected == before.rejected and after.frames_in > before.frames_in  # only good frames came
    # Zenoh gathers fragments up to its limit (64 MiB) before it drops the message: at most that much
    # more, where the 1 GiB default reassembled all 256 MiB and the callback copied it (+512 MiB).
    assert hwm1 - max(hwm0, rss0) < 128 * 1024, "the daemon reassembled the 256 MiB payload"
    pub.undeclare()


@pytest.mark.zenoh
@pytest.mark.timeout(90)
def test_burst_from_2000_sonars_logs_a_few_lines_and_counts_the_rest(stack):
    import json

    import zenoh

    image = np.zeros((192, 192), np.uint8)
    before = stack.idle_status()
    start = len(stack.daemon.err().splitlines())
    for i in range(2000):
        key = frame_key(f"many{i}")
        payload = encode_frame(Frame(0, time.time_ns(), f"many{i}", image))
        stack.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
    after = stack.idle_status(60)
    time.sleep(0.5)  # the next status periods' summary lines
    lines = [json.loads(x) for x in stack.daemon.err().splitlines()[start:] if x.startswith("{")]
    dropped_lines = [x for x in lines if x["event"] == "dropped"]
    summaries = [x for x in dropped_lines if "n" in x]
    refused = after.dropped - before.dropped
    logged = len(dropped_lines) - len(summaries)
    print(f"2000 sonars: {refused} dropped, {logged} lines + {len(summaries)} summaries, {len(lines)} lines")
    assert after.frames_in - before.frames_in == 2000 and refused > 1000
    assert len(lines) <= 40 and logged <= 10
    assert logged + sum(x["n"] for x in summaries) == refused  # every refused frame logged or counted
