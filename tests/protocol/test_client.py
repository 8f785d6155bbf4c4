"""Key expressions, session flags, and the Zenoh client over real sessions on 127.0.0.1."""

from __future__ import annotations

import argparse
import json
import socket
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from sonar_proposals.protocol import (
    DecodeError,
    FanGeometry,
    Frame,
    ProposalSet,
    Status,
    SubscriberClosed,
    ZenohConfigError,
    decode_frame,
    encode_frame,
    encode_message,
    frame_key,
    frames_wildcard,
    keys,
    proposals_key,
    proposals_wildcard,
    service_id_from_key,
    sonar_id_from_key,
    status_key,
    status_wildcard,
)

# ----------------------------------------------------------------------------- keys (no zenoh)


def test_key_scheme():
    assert frame_key("fls1") == "sonar/fls1/frame"
    assert proposals_key("fls1", prefix="lab/tank") == "lab/tank/fls1/proposals"
    assert status_key("svc-1") == "sonar/service/svc-1/status"
    assert frames_wildcard() == "sonar/*/frame" and frames_wildcard("a/b") == "a/b/*/frame"
    assert proposals_wildcard() == "sonar/*/proposals" and proposals_wildcard("x", "p") == "p/x/proposals"
    assert proposals_wildcard(prefix="p") == "p/*/proposals"
    assert status_wildcard() == "sonar/service/*/status" and status_wildcard("s", "p") == "p/service/s/status"
    assert sonar_id_from_key("sonar/fls1/frame") == "fls1"
    assert sonar_id_from_key("lab/tank/fls1/proposals", prefix="lab/tank") == "fls1"
    assert service_id_from_key("sonar/service/svc-1/status") == "svc-1"


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "$x", "a?", "a#b", "@svc", "a b", "tab\t", "x" * 256])
def test_invalid_ids(bad):
    with pytest.raises(ValueError, match="invalid sonar id"):
        frame_key(bad)
    with pytest.raises(ValueError, match="invalid service id"):
        status_key(bad)


@pytest.mark.parametrize(
    "key,prefix",
    [
        ("other/fls1/frame", "sonar"),
        ("sonar/fls1/status", "sonar"),
        ("sonar/a/b/frame", "sonar"),
        ("sonar/*/frame", "sonar"),
    ],
)
def test_sonar_id_from_bad_key(key, prefix):
    with pytest.raises(ValueError):
        sonar_id_from_key(key, prefix)


@pytest.mark.parametrize("prefix", ["", "/sonar", "sonar/", "a//b", "so*nar", "a/@b"])
def test_invalid_prefix(prefix):
    with pytest.raises(ValueError, match="invalid key prefix"):
        frame_key("fls1", prefix=prefix)
    with pytest.raises(ValueError):
        keys.service_id_from_key("x/service/a/status", prefix)


def test_add_zenoh_arguments_parses_example_flags():
    from sonar_proposals.protocol import add_zenoh_arguments, config_from_args

    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    args = parser.parse_args(
        ["-m", "client", "-e", "tcp/10.0.0.1:7447", "--zenoh", "tcp/10.0.0.2:7447", "-l", "tcp/127.0.0.1:0"]
        + ["--cfg", "transport/unicast/max_links:2", "--no-multicast-scouting"]
    )
    assert args.connect == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"] and args.no_multicast_scouting
    conf = config_from_args(args)
    assert "client" in conf.get_json("mode") and "10.0.0.2" in conf.get_json("connect/endpoints")
    assert conf.get_json("transport/unicast/max_links") == "2"
    assert conf.get_json("scouting/multicast/enabled") == "false"
    with pytest.raises(ZenohConfigError, match="KEY:VALUE"):
        config_from_args(argparse.Namespace(cfg=["no-colon"]))
    with pytest.raises(ZenohConfigError, match="zenoh mode"):
        config_from_args(argparse.Namespace(mode="satellite"))


def test_connect_retry_default_unless_the_user_set_one():
    from sonar_proposals.protocol import DEFAULT_CONNECT_RETRY, make_config

    assert make_config().get_json("connect/retry") in ("null", "")  # Zenoh's own default, untouched
    conf = make_config(mode="client", connect=["tcp/127.0.0.1:1"], connect_retry=DEFAULT_CONNECT_RETRY)
    assert json.loads(conf.get_json("connect/retry")) == {
        "period_init_ms": 250,
        "period_max_ms": 1000,
        "period_increase_factor": 2,
    }
    mine = make_config(cfg=['connect/retry:{"period_init_ms":50}'], connect_retry=DEFAULT_CONNECT_RETRY)
    assert json.loads(mine.get_json("connect/retry"))["period_init_ms"] == 50  # --cfg wins


def test_decode_sample_checks_the_key():
    from sonar_proposals.protocol import decode_sample

    payload = encode_frame(Frame(4, 5, "fls1", np.zeros((2, 3), np.uint8)))
    frame = decode_sample("frame", "sonar/fls1/frame", payload, "sonar")
    assert (frame.seq, frame.sonar_id, frame.image.shape) == (4, "fls1", (2, 3))
    assert decode_sample("frame", "lab/x/fls1/frame", payload, "lab/x").seq == 4
    cases = [
        ("frame", "sonar/fls2/frame", payload, "id 'fls1' in the payload does not match the key's 'fls2'"),
        ("frame", "other/fls1/frame", payload, "not a frame key"),
        ("frame", "sonar/fls1/frame", payload[:-1], "pixel byte count mismatch"),
        ("proposals", "sonar/fls1/proposals", payload, "wrong message type: expected 2"),
        ("status", "sonar/service/s/status", b"junk", "shorter than the 8-byte header"),
    ]
    for kind, key, data, problem in cases:
        with pytest.raises(DecodeError, match=problem):
            decode_sample(kind, key, data, "sonar")


# ----------------------------------------------------------------------------- real zenoh sessions


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def sessions() -> Iterator[tuple]:
    from sonar_proposals.protocol import open_session

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    a = open_session(mode="peer", listen=[endpoint], no_multicast_scouting=True)
    b = None
    try:
        b = open_session(mode="peer", connect=[endpoint], no_multicast_scouting=True)
        yield a, b
    finally:
        if b is not None:
            b.close()
        a.close()


def wait_until(
    cond: Callable[[], object], timeout: float = 5.0, poke: Callable[[], object] | None = None
) -> None:
    """Poll ``cond``; call ``poke`` (e.g. publish again) each round until declarations have propagated."""
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        if poke is not None:
            poke()
        time.sleep(0.05)


def pset(seq: int, sonar_id: str = "fls1") -> ProposalSet:
    boxes = np.array([[0, 0, 10, 10], [5, 5, 6, 9]], np.float32)
    return ProposalSet(seq, 1000 + seq, sonar_id, "model-a", 12, boxes, np.array([0.9, 0.2], np.float32))


@pytest.mark.zenoh
def test_frame_publisher_to_raw_subscriber(sessions):
    from sonar_proposals.protocol import FramePublisher

    a, b = sessions
    got: list[tuple[str, bytes]] = []
    sub = b.declare_subscriber(
        frames_wildcard(), lambda s: got.append((str(s.key_expr), s.payload.to_bytes()))
    )
    image = np.arange(20, dtype=np.float32).reshape(4, 5)
    image[0, 0] = np.nan
    geom = FanGeometry(2.5, 4.0, 0.1, 0.0)
    with FramePublisher(a, "fls1") as pub:
        assert pub.wait_for_subscriber(5.0) and pub.matching
        wait_until(lambda: got, poke=lambda: pub.publish(image, geometry=geom))
        sent = pub.publish(image, seq=100, stamp_ns=123, geometry=geom)
        wait_until(lambda: any(decode_frame(p).seq == 100 for _, p in got))
        assert pub.publish(image).seq == 101
    key, payload = next((k, p) for k, p in got if decode_frame(p).seq == 100)
    assert key == "sonar/fls1/frame" and sonar_id_from_key(key) == "fls1"
    assert decode_frame(payload) == sent and sent.stamp_ns == 123
    seqs = [decode_frame(p).seq for _, p in got]
    assert seqs == sorted(seqs)  # auto seq counts up from 0 (early sets may precede the route)
    sub.undeclare()


@pytest.mark.zenoh
def test_wait_for_subscriber_waits_until_one_matches_or_stop(sessions):
    from sonar_proposals.protocol import FramePublisher

    a, b = sessions
    with FramePublisher(a, "nobody", prefix="unheard") as lonely:  # no subscriber under this prefix
        assert not lonely.wait_for_subscriber(0.1)
        stop, result = threading.Event(), []
        waiter = threading.Thread(target=lambda: result.append(lonely.wait_for_subscriber(600.0, stop)))
        waiter.start()
        stop.set()  # returns on stop, long before its 600 s
        waiter.join(30)
        assert not waiter.is_alive() and result == [False]
        stop.clear()
        waiter = threading.Thread(target=lambda: result.append(lonely.wait_for_subscriber(600.0, stop)))
        waiter.start()
        sub = b.declare_subscriber(frame_key("nobody", "unheard"), lambda s: None)  # one matches meanwhile
        waiter.join(30)
        assert not waiter.is_alive() and result == [False, True]
        sub.undeclare()


@pytest.mark.zenoh
def test_proposal_subscriber_callback_and_iterator(sessions):
    from sonar_proposals.protocol import ProposalPublisher, ProposalSubscriber

    a, b = sessions
    received: list[ProposalSet] = []
    done = threading.Event()

    def on_set(msg: ProposalSet) -> None:
        received.append(msg)
        if msg.seq == 7:
            done.set()

    cb_sub = ProposalSubscriber(b, callback=on_set)
    it_sub = ProposalSubscriber(b, sonar_id="fls2", queue_size=16)
    raw = a.declare_publisher(proposals_key("fls1"))
    try:
        wait_until(lambda: received, poke=lambda: raw.put(encode_message(pset(0))))
        raw.put(encode_message(pset(7)))
        assert done.wait(5.0)
        assert received[-1] == pset(7) and cb_sub.errors == 0
        with pytest.raises(RuntimeError):
            cb_sub.get(0.1)
        with ProposalPublisher(a) as pub:  # fls2: only the iterator subscriber wants it
            wait_until(lambda: it_sub.received, poke=lambda: pub.publish(pset(0, "fls2")))
            while it_sub.get(timeout=0.2) is not None:
                pass
            for seq in (1, 2, 3):
                pub.publish(pset(seq, "fls2"))
            got = [it_sub.get(timeout=5.0) for _ in range(3)]
            assert [m.seq for m in got if m is not None] == [1, 2, 3] and it_sub.dropped == 0
            pub.publish(pset(4, "fls2"))
            assert next(iter(it_sub)).seq == 4
        wait_until(lambda: {m.sonar_id for m in received} == {"fls1", "fls2"})  # the callback sub is "*"
    finally:
        raw.undeclare()
        cb_sub.close()
        it_sub.close()
    with pytest.raises(SubscriberClosed):  # closed and drained: not a timeout
        it_sub.get(timeout=0.1)
    assert list(it_sub) == []


@pytest.mark.zenoh
def test_get_tells_a_timeout_from_a_closed_subscriber(sessions):
    from sonar_proposals.protocol import ProposalPublisher, ProposalSubscriber

    a, b = sessions
    sub = ProposalSubscriber(b, "fls1")
    assert sub.get(timeout=0.05) is None  # nothing came: a timeout
    with ProposalPublisher(a) as pub:
        wait_until(lambda: sub.received, poke=lambda: pub.publish(pset(0)))
    sub.close()
    drained = []
    with pytest.raises(SubscriberClosed):
        while True:
            drained.append(sub.get(timeout=0))
    assert drained and None not in drained  # the sets queued before close() came first
    waiting = ProposalSubscriber(b, "nothing-comes")
    outcome: list[object] = []

    def wait_forever():
        try:
            outcome.append(waiting.get())
        except SubscriberClosed as exc:
            outcome.append(exc)

    t = threading.Thread(target=wait_forever)
    t.start()
    waiting.close()  # wakes the get() waiting without a timeout
    t.join(30)
    assert not t.is_alive() and len(outcome) == 1 and isinstance(outcome[0], SubscriberClosed)


@pytest.mark.zenoh
def test_each_received_set_names_the_service_that_answered(sessions):
    from sonar_proposals.protocol import ProposalPublisher, ProposalSubscriber, answered_by

    a, b = sessions
    raw_samples: list[object] = []
    raw = b.declare_subscriber(proposals_key("fls1"), raw_samples.append)
    with ProposalSubscriber(b, "fls1") as sub, ProposalPublisher(a, service_id="proposald-a") as pub:
        wait_until(lambda: sub.received, poke=lambda: pub.publish(pset(0)))
        pub.publish(pset(5))
        got = sub.get(timeout=10)
        while got is not None and got.seq != 5:
            got = sub.get(timeout=10)
        assert got is not None and got.answered_by == "proposald-a"
        assert got == pset(5) and pset(5).answered_by is None  # not part of the message: == ignores it
        plain = a.declare_publisher(proposals_key("fls1"))
        plain.put(encode_message(pset(6)))  # no attachment (another publisher may send none)
        plain.put(encode_message(pset(7)), attachment=b"not an id/")  # not a valid service id
        got = [sub.get(timeout=10) for _ in range(2)]
        assert [(m.seq, m.answered_by) for m in got if m is not None] == [(6, None), (7, None)]
        plain.undeclare()
    raw.undeclare()
    assert answered_by(raw_samples[-1]) is None and answered_by(raw_samples[0]) == "proposald-a"


@pytest.mark.zenoh
def test_latest_only_keeps_newest(sessions):
    from sonar_proposals.protocol import ProposalSubscriber

    a, b = sessions
    raw = a.declare_publisher(proposals_key("fls1"))
    with ProposalSubscriber(b, "fls1", latest_only=True) as sub:
        wait_until(lambda: sub.received, poke=lambda: raw.put(encode_message(pset(0))))
        time.sleep(0.2)  # let in-flight warm-up sets land
        while sub.get(timeout=0.1) is not None:
            pass
        before_received, before_dropped = sub.received, sub.dropped
        for seq in range(1, 21):
            raw.put(encode_message(pset(seq)))
        wait_until(lambda: sub.received - before_received >= 20)
        time.sleep(0.2)  # set 20 is the last one sent: once everything has landed it is the one kept
        newest = sub.get(timeout=1.0)
        assert newest is not None and newest.seq == 20
        assert sub.get(timeout=0.1) is None
        assert sub.dropped - before_dropped >= 19
    raw.undeclare()


@pytest.mark.zenoh
def test_malformed_payloads_are_counted_not_fatal(sessions, caplog):
    from sonar_proposals.protocol import StatusPublisher, StatusSubscriber

    a, b = sessions
    status = Status("svc-1", "model-a", 3.5, 10, 8, 1, 1, "boom", 1.5, 2.5, float("nan"), 99)
    raw = a.declare_publisher(status_key("svc-1"))
    with StatusSubscriber(b) as sub, StatusPublisher(a) as pub:
        wait_until(lambda: sub.received, poke=lambda: pub.publish(status))
        start = sub.errors
        raw.put(b"garbage")
        raw.put(encode_message(pset(1)))  # a valid message of the wrong type
        raw.put(encode_message(Status("svc-2", "m", 0.0, 0, 0, 0, 0)))  # payload id differs from the key's
        wait_until(lambda: sub.errors - start >= 3)
        assert "bad magic" in sub.last_error or "does not match" in sub.last_error
        n = sub.received
        pub.publish(status)
        wait_until(lambda: sub.received > n)
        msg = sub.get(timeout=1.0)
        assert msg == status
    raw.undeclare()
    assert "malformed message" in caplog.text


@pytest.mark.zenoh
def test_keyed_publishers_are_bounded(sessions):
    """A service answering ever new sonar ids keeps at most MAX_KEYED_PUBLISHERS Zenoh publishers
    (least recently used out); an evicted key still publishes (a new publisher is declared)."""
    from sonar_proposals.protocol import ProposalPublisher, ProposalSubscriber
    from sonar_proposals.protocol.client import MAX_KEYED_PUBLISHERS

    a, b = sessions
    with ProposalSubscriber(b) as sub, ProposalPublisher(a) as pub:
        wait_until(lambda: sub.received, poke=lambda: pub.publish(pset(0, "s0")))
        for i in range(1, MAX_KEYED_PUBLISHERS + 10):
            pub.publish(pset(i, f"s{i}"))
        assert len(pub._publishers) == MAX_KEYED_PUBLISHERS
        assert "sonar/s0/proposals" not in pub._publishers  # the oldest went out
        wait_until(
            lambda: any(m.seq == 999 for m in list(sub._queue)), poke=lambda: pub.publish(pset(999, "s0"))
        )
        assert len(pub._publishers) == MAX_KEYED_PUBLISHERS
