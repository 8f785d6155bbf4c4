"""sonar-proposald's start and stop as a real process, with real Zenoh sessions over tcp on 127.0.0.1:
exit codes, SIGTERM/SIGINT during work, the final Status's accounting (docs/SERVICE.md, Stop)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from sonar_proposals.protocol import Frame, ProposalSet, Status, encode_frame, frame_key
from sonar_proposals.protocol.session import DEFAULT_CONNECT_RETRY, make_config

DAEMON = "sonar_proposals.runtime.service"


def _listening_daemon(spawn, flags: str, name: str):
    """The daemon listening on a free port with ``flags``, once started, and a peer session to it."""
    import zenoh

    endpoint = f"tcp/127.0.0.1:{spawn.free_port()}"
    daemon = spawn.python(DAEMON, "-l", endpoint, "--no-multicast-scouting", *flags.split(), name=name)
    spawn.wait_for(lambda: "start" in daemon.err() or not daemon.alive(), 45, "the daemon to start")
    return daemon, zenoh.open(
        make_config(
            connect_retry=DEFAULT_CONNECT_RETRY, mode="peer", connect=[endpoint], no_multicast_scouting=True
        )
    )


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_demo_then_sigterm_exits_0_with_a_final_status(svc_spawn):
    from sonar_proposals.protocol import ProposalSubscriber, StatusSubscriber

    flags = "--demo --demo-rate 10 --service-id svc-demo --status-period 30"
    daemon, session = _listening_daemon(svc_spawn, flags, "demo-daemon")
    statuses: list[Status] = []
    psets: list[ProposalSet] = []
    subs = [
        StatusSubscriber(session, callback=statuses.append),
        ProposalSubscriber(session, "demo", callback=psets.append),
    ]
    try:
        svc_spawn.wait_for(lambda: len(psets) >= 2, 30, "demo proposals")
        assert psets[-1].range_m is not None and len(psets[-1].scores) > 0
        t_signal = time.time_ns()
        t0 = time.monotonic()
        daemon.popen.send_signal(signal.SIGTERM)
        rc = daemon.wait(10)  # a shutdown that waited for the next Status (--status-period 30) times out
        print(f"SIGTERM -> exit {rc} in {time.monotonic() - t0:.2f} s")  # a figure (docs/SERVICE.md)
        assert rc == 0, daemon.err()
        final = svc_spawn.wait_for(
            lambda: [s for s in statuses if s.stamp_ns >= t_signal], 5, "a final Status"
        )[-1]
        assert final.service_id == "svc-demo" and final.processed >= 2
        assert final.frames_in == final.processed + final.dropped + final.rejected
        assert "demo seq=" in daemon.out() and "proposals=" in daemon.out()
    finally:
        for s in subs:
            s.close()
        session.close()


@pytest.mark.zenoh
@pytest.mark.timeout(90)
def test_two_workers_answer_a_sonar_in_order_and_account_for_every_frame(svc_spawn):
    import zenoh
    from sonar_proposals.protocol import ProposalSubscriber, StatusSubscriber

    flags = "--service-id svc-two --threads 2 --log-format json --status-period 0.2"
    daemon, session = _listening_daemon(svc_spawn, flags, "two-workers")
    assert '"workers": 2' in daemon.err(), daemon.err()
    statuses: list[Status] = []
    seqs: list[int] = []
    subs = [
        StatusSubscriber(session, "svc-two", callback=statuses.append),
        ProposalSubscriber(session, "two", callback=lambda p: seqs.append(p.seq)),
    ]
    pub = session.declare_publisher(frame_key("two"), congestion_control=zenoh.CongestionControl.BLOCK)
    try:
        svc_spawn.wait_for(lambda: statuses, 20, "a Status")
        rng = np.random.default_rng(1)
        n = 300
        for seq in range(n):  # about as fast as two workers go: both busy, some frames dropped
            pub.put(
                encode_frame(Frame(seq, time.time_ns(), "two", rng.integers(0, 255, (240, 192), np.uint8)))
            )
            time.sleep(0.002)
        svc_spawn.wait_for(lambda: seqs and seqs[-1] == n - 1, 30, "the last frame answered")
        time.sleep(0.3)
        print(f"two workers: {len(seqs)} of {n} frames answered")
        assert seqs == sorted(set(seqs)) and len(seqs) >= 2  # in order, none twice
        t_signal = time.time_ns()
        daemon.popen.send_signal(signal.SIGTERM)
        assert daemon.wait(10) == 0, daemon.err()
        final = svc_spawn.wait_for(
            lambda: [s for s in statuses if s.stamp_ns >= t_signal], 5, "a final Status"
        )[-1]
        assert final.frames_in == n and final.processed == len(seqs) and final.rejected == 0
        assert final.processed + final.dropped == n
        assert "Traceback" not in daemon.err()
    finally:
        pub.undeclare()
        for s in subs:
            s.close()
        session.close()


@pytest.mark.timeout(90)
def test_unusable_model_exits_2_with_one_line(tmp_path):
    corrupt = tmp_path / "corrupt.onnx"
    corrupt.write_bytes(np.random.default_rng(0).bytes(4096))
    runs = {
        what: subprocess.Popen(
            [sys.executable, "-m", DAEMON, "--model", str(path), "--no-multicast-scouting"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for what, path in (("missing", tmp_path / "missing.onnx"), ("corrupt", corrupt))
    }
    for what, proc in runs.items():
        out, err = proc.communicate(timeout=80)
        lines = err.strip().splitlines()
        assert proc.returncode == 2, (what, err)
        assert len(lines) == 1 and "error" in lines[0] and ".onnx" in lines[0], (what, err)
        assert "Traceback" not in err and out == ""


def _start_busy_daemon(spawn, name: str):
    """A daemon serving its own demo frames, started and waited for like a supervisor would."""
    endpoint = f"tcp/127.0.0.1:{spawn.free_port()}"
    flags = f"-l {endpoint} --no-multicast-scouting --service-id {name} --demo --demo-rate 20"
    daemon = spawn.python(DAEMON, *flags.split(), name=name)
    spawn.wait_for(lambda: "demo seq=0 " in daemon.out() or not daemon.alive(), 60, f"{name} to serve")
    return daemon


@pytest.mark.zenoh
@pytest.mark.timeout(240)
def test_second_signal_during_shutdown_still_exits_0(svc_spawn):
    """Shutdown takes 0.06-0.25 s, then Python's finalization (Zenoh's threads) 0.1 s more: a second
    signal 60-160 ms after the first used to land there, on the default handler (exit 130 / -2)."""
    import random

    rnd = random.Random(5)
    codes = []
    for run in range(10):
        daemon = _start_busy_daemon(svc_spawn, f"svc-sig{run}")
        sig = signal.SIGINT if run % 2 == 0 else signal.SIGTERM
        daemon.popen.send_signal(sig)
        time.sleep(rnd.uniform(0.06, 0.16))
        daemon.popen.send_signal(sig)
        if run >= 8:  # a third signal may hasten the exit, never change it
            time.sleep(0.03)
            daemon.popen.send_signal(sig)
        codes.append(daemon.wait(10))
        assert "Traceback" not in daemon.err(), daemon.err()
    print(f"exit codes: {codes}")
    assert codes == [0] * 10
