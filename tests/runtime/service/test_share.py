"""Sharing sonars among services (runtime/service/share.py): rendezvous hashing, and two real services
sharing six sonars through a real router on 127.0.0.1, one of them then killed."""

from __future__ import annotations

import signal
import time
from collections import Counter

import numpy as np
import pytest
from sonar_proposals.protocol import Frame, encode_frame, frame_key
from sonar_proposals.protocol.session import DEFAULT_CONNECT_RETRY, make_config
from sonar_proposals.runtime.service.share import Sharing, owner_of, rendezvous_score

DAEMON = "sonar_proposals.runtime.service"
SONARS = [f"s{i}" for i in range(6)]


def test_rendezvous_owner_is_stable_and_only_a_dead_owners_sonars_move():
    assert (
        rendezvous_score("svc-a", "s0") == rendezvous_score("svc-a", "s0") != rendezvous_score("svc-b", "s0")
    )
    ids = ["svc-a", "svc-b", "svc-c"]
    before = {s: owner_of(s, ids) for s in (f"sonar{i}" for i in range(200))}
    assert set(before.values()) == set(ids)  # 200 sonars over 3 services: each gets some
    after = {s: owner_of(s, ["svc-a", "svc-c"]) for s in before}
    assert all(after[s] == before[s] for s in before if before[s] != "svc-b")  # the survivors keep theirs
    assert {before[s] for s in before if after[s] != before[s]} == {"svc-b"}
    assert owner_of("x", ["only"]) == "only" and owner_of("x", ids) == owner_of("x", reversed(ids))


def test_sharing_tracks_the_live_set():
    sh = Sharing("svc-a")
    assert sh.live() == ("svc-a",) and sh.owns("anything")
    assert sh.update("svc-b", True) and not sh.update("svc-b", True) and not sh.update("svc-a", False)
    assert sh.live() == ("svc-a", "svc-b")
    assert [sh.owns(s) for s in SONARS] == [owner_of(s, ["svc-a", "svc-b"]) == "svc-a" for s in SONARS]
    assert sh.update("svc-b", False) and sh.live() == ("svc-a",)


@pytest.mark.zenoh
@pytest.mark.timeout(120)
def test_two_services_answer_each_frame_once_and_the_survivor_takes_over(svc_spawn):
    import zenoh
    from sonar_proposals.protocol import answered_by, decode_sample

    port = svc_spawn.free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    svc_spawn.router(port)
    session = zenoh.open(
        make_config(
            mode="client", connect=[endpoint], no_multicast_scouting=True, connect_retry=DEFAULT_CONNECT_RETRY
        )
    )
    answers: list[tuple[str, int, str | None]] = []

    def on_proposals(sample):
        p = decode_sample("proposals", str(sample.key_expr), sample.payload.to_bytes(), "sonar")
        answers.append((p.sonar_id, p.seq, answered_by(sample)))

    sub = session.declare_subscriber("sonar/*/proposals", on_proposals)
    flags = f"-m client -e {endpoint} --no-multicast-scouting --share --status-period 0.2"
    daemons = {
        sid: svc_spawn.python(DAEMON, *flags.split(), "--service-id", sid, name=sid)
        for sid in ("svc-a", "svc-b")
    }
    for sid, d in daemons.items():
        svc_spawn.wait_for(
            lambda d=d: ("among 2 live services" in d.err() and " start " in d.err()) or not d.alive(),
            60,
            f"{sid} sees 2",
        )
    image = np.zeros((192, 192), np.uint8)

    def round_answered(seq: int, expected: dict[str, str]) -> None:
        for s in SONARS:  # blocking: six 37 KB frames back to back may overrun a dropping queue
            payload = encode_frame(Frame(seq, time.time_ns(), s, image))
            session.put(frame_key(s), payload, congestion_control=zenoh.CongestionControl.BLOCK)
        svc_spawn.wait_for(lambda: {a[0] for a in answers if a[1] == seq} == set(SONARS), 30, f"round {seq}")
        time.sleep(0.5)  # a second answer would have come by now
        got = Counter((a[0], a[2]) for a in answers if a[1] == seq)
        assert got == Counter({(s, sid): 1 for s, sid in expected.items()}), got

    # hand-checked with owner_of: s1 and s4 go to svc-b, the other four to svc-a
    shared = {"s0": "svc-a", "s1": "svc-b", "s2": "svc-a", "s3": "svc-a", "s4": "svc-b", "s5": "svc-a"}
    assert shared == {s: owner_of(s, ["svc-a", "svc-b"]) for s in SONARS}
    for seq in range(3):
        round_answered(seq, shared)
    daemons["svc-a"].stop(signal.SIGKILL)
    b = daemons["svc-b"]
    t0 = time.monotonic()
    svc_spawn.wait_for(lambda: "among 1 live services" in b.err(), 20, "svc-b to see svc-a gone")
    print(f"svc-a killed: svc-b took over its sonars after {time.monotonic() - t0:.2f} s")
    for seq in range(3, 5):
        round_answered(seq, dict.fromkeys(SONARS, "svc-b"))
    assert b.alive()
    sub.undeclare()
    session.close()
