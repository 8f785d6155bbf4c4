"""sd_notify (runtime/service/notify.py): this test plays systemd's side with a real unix datagram socket.

The process test runs a real ``sonar-proposald --demo`` with NOTIFY_SOCKET and WATCHDOG_USEC set, its
stdout a pipe that the test leaves unread at first: once the pipe is full, the worker thread blocks in
its write of a demo line (a real hang: a consumer that stopped reading), the main thread goes on. The
watchdog pings must then stop for a whole interval (systemd would restart the service), resume when
the pipe is drained, and SIGTERM must bring STOPPING=1.
"""

from __future__ import annotations

import fcntl
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid

import pytest
from sonar_proposals.runtime.service.notify import Notifier, socket_address, status_text, watchdog_interval

DAEMON = "sonar_proposals.runtime.service"
INTERVAL_S = 1.0  # WATCHDOG_USEC of the process test


def test_socket_address_path_and_abstract():
    assert socket_address("/run/systemd/notify") == "/run/systemd/notify"
    assert socket_address("@sonar/notify") == b"\0sonar/notify"
    with pytest.raises(ValueError, match="absolute path or @name"):
        socket_address("run/notify")


def test_watchdog_interval_from_usec_and_pid():
    assert watchdog_interval({"WATCHDOG_USEC": "2500000"}) == 2.5
    assert watchdog_interval({"WATCHDOG_USEC": "2500000", "WATCHDOG_PID": str(os.getpid())}) == 2.5
    assert watchdog_interval({"WATCHDOG_USEC": "2500000", "WATCHDOG_PID": str(os.getpid() + 1)}) is None
    assert watchdog_interval({"WATCHDOG_USEC": "0"}) is None
    assert watchdog_interval({"WATCHDOG_USEC": "soon"}) is None
    assert watchdog_interval({}) is None


def test_notifier_sends_datagrams_to_an_abstract_socket():
    name = f"sonar-test-{uuid.uuid4().hex}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as systemd:
        systemd.bind(b"\0" + name.encode())
        n = Notifier.from_env({"NOTIFY_SOCKET": "@" + name})
        assert n.ready("serving\nline two") and n.send(watchdog=1) and n.stopping()
        got = [systemd.recv(4096) for _ in range(3)]
        n.close()
    assert got == [b"READY=1\nSTATUS=serving line two", b"WATCHDOG=1", b"STOPPING=1\nSTATUS=stopping"]


def test_notifier_without_socket_or_listener_does_nothing(tmp_path, caplog):
    assert not Notifier.from_env({}).enabled and not Notifier.from_env({}).send(ready=1)
    n = Notifier(str(tmp_path / "nobody"))  # no systemd there: a warning once, never an exception
    assert not n.send(ready=1) and not n.send(watchdog=1)
    assert sum("cannot notify systemd" in r.getMessage() for r in caplog.records) == 1


def test_status_text_names_the_counters():
    from sonar_proposals.protocol import Status

    st = Status("svc", "fast-1", 3.0, 10, 7, 2, 1, latency_p50_ms=12.34)
    assert status_text(st) == "fast-1: frames_in=10 processed=7 dropped=2 rejected=1, p50 12.3 ms"


# ----------------------------------------------------------------------------- a real service


class Systemd:
    """The receiving end of NOTIFY_SOCKET: every datagram, parsed, with its arrival time."""

    def __init__(self, path: str):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(path)
        self.got: list[tuple[float, dict[str, str]]] = []

    def until(self, pred, timeout: float) -> dict[str, str] | None:
        """Read until a message satisfies ``pred`` (returned) or ``timeout`` seconds pass (None)."""
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            self.sock.settimeout(left)
            try:
                raw = self.sock.recv(65536)
            except TimeoutError:
                return None
            msg = dict(line.split("=", 1) for line in raw.decode().splitlines())
            self.got.append((time.monotonic(), msg))
            if pred(msg):
                return msg
        return None


def processed(msg: dict[str, str]) -> int:
    m = re.search(r"processed=(\d+)", msg.get("STATUS", ""))
    return int(m.group(1)) if m else -1


def full_pipe(room: int) -> tuple[int, int]:
    """A pipe with only about ``room`` bytes free: the writer blocks once it has written them."""
    r, w = os.pipe()
    fcntl.fcntl(w, fcntl.F_SETPIPE_SZ, 4096)
    size = fcntl.fcntl(w, fcntl.F_GETPIPE_SZ)
    os.set_blocking(w, False)
    os.write(w, b"#" * (size - room))
    os.set_blocking(w, True)
    return r, w


@pytest.mark.zenoh
def test_ready_status_watchdog_stops_on_a_hung_worker_and_stopping(tmp_path):
    path = str(tmp_path / "notify")
    if len(path) > 100:  # sun_path holds 108 bytes
        path = f"/tmp/sonar-notify-{uuid.uuid4().hex}"
    systemd = Systemd(path)
    r, w = full_pipe(room=1500)  # ~30 demo lines, then the worker's print blocks
    env = {**os.environ, "NOTIFY_SOCKET": path, "WATCHDOG_USEC": str(int(INTERVAL_S * 1e6))}
    args = ["--demo", "--demo-rate", "20", "--no-multicast-scouting", "--status-period", "0.2"]
    with open(tmp_path / "stderr", "wb") as err:
        proc = subprocess.Popen([sys.executable, "-m", DAEMON, *args], stdout=w, stderr=err, env=env)
    os.close(w)
    try:
        ready = systemd.until(lambda m: "READY" in m, 60)
        assert ready is not None, (tmp_path / "stderr").read_text()
        assert "with model" in ready["STATUS"]  # sent once the model is loaded and the session open
        assert not any("WATCHDOG" in m for _, m in systemd.got[:-1])  # no ping before READY
        assert systemd.until(lambda m: "WATCHDOG" in m, 30)  # worker alive: pinged
        assert systemd.until(lambda m: processed(m) > 0, 30)  # STATUS carries the counters

        # The pipe fills, the worker hangs in its write: a whole interval without a ping must follow.
        quiet = False
        deadline = time.monotonic() + 60
        while not quiet and time.monotonic() < deadline:
            quiet = systemd.until(lambda m: "WATCHDOG" in m, INTERVAL_S) is None
        assert quiet, "watchdog pings never stopped"
        stuck = [m for _, m in systemd.got if "silent for" in m.get("STATUS", "")]
        assert proc.poll() is None and stuck  # the main thread still reports, and says why

        # Drained, the worker goes on: pings resume, more frames are processed.
        before = max(processed(m) for _, m in systemd.got)
        drain = threading.Thread(target=lambda: [None for _ in iter(lambda: os.read(r, 65536), b"")])
        drain.start()
        assert systemd.until(lambda m: "WATCHDOG" in m, 30)
        assert systemd.until(lambda m: processed(m) > before, 30)

        proc.send_signal(signal.SIGTERM)
        assert systemd.until(lambda m: m.get("STOPPING") == "1", 30)
        assert proc.wait(30) == 0
        drain.join(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(r)
        systemd.sock.close()
