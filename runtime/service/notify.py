"""systemd's notification protocol (sd_notify), spoken by ``sonar-proposald`` itself: no dependency.

When systemd starts a ``Type=notify`` unit it sets ``NOTIFY_SOCKET`` (a unix datagram socket: a path,
or ``@name`` for Linux's abstract namespace) and, with ``WatchdogSec=``, ``WATCHDOG_USEC`` (the interval
in microseconds) and ``WATCHDOG_PID`` (the process meant; another process must not ping). Each datagram
is newline-separated ``KEY=VALUE`` lines:

- ``READY=1`` once the model is loaded and the Zenoh session open (runtime/service/main.py);
- ``STATUS=...`` with the counters, at every Status (``systemctl status`` shows it);
- ``WATCHDOG=1`` every half interval while every worker is alive and not stuck (:class:`Heartbeat`):
  a worker beats whenever it takes a frame or has waited :data:`HEARTBEAT_S` for one, so a worker
  blocked in the engine or in a write stops the pings and systemd restarts the service after the
  interval (``Restart=on-failure``);
- ``STOPPING=1`` when shutdown begins.

Without ``NOTIFY_SOCKET`` every call is a no-op. A send that fails is logged once, never raised.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections.abc import Mapping
from typing import Any

from .logs import log_event

logger = logging.getLogger(__name__)
HEARTBEAT_S = 0.25  # an idle worker beats at least this often (its wait for a frame times out)


def socket_address(name: str) -> str | bytes:
    """The ``sendto`` address of ``NOTIFY_SOCKET``: a path, or ``@name`` as an abstract socket."""
    if name.startswith("@"):
        return b"\0" + name[1:].encode()
    if not name.startswith("/"):
        raise ValueError(f"NOTIFY_SOCKET must be an absolute path or @name, got {name!r}")
    return name


def watchdog_interval(environ: Mapping[str, str] | None = None, pid: int | None = None) -> float | None:
    """``WATCHDOG_USEC`` in seconds, or None: unset, not a positive integer, or ``WATCHDOG_PID`` names
    another process."""
    env = os.environ if environ is None else environ
    usec, owner = env.get("WATCHDOG_USEC", ""), env.get("WATCHDOG_PID", "")
    if not usec.isdigit() or int(usec) == 0:
        return None
    if owner and (not owner.isdigit() or int(owner) != (os.getpid() if pid is None else pid)):
        return None
    return int(usec) / 1e6


class Notifier:
    """Sends sd_notify datagrams to ``address`` (``NOTIFY_SOCKET``'s value); with None, does nothing."""

    def __init__(self, address: str | None):
        self.address = socket_address(address) if address else None
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()
        self._failed = False

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> Notifier:
        env = os.environ if environ is None else environ
        return cls(env.get("NOTIFY_SOCKET") or None)

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def send(self, **fields: Any) -> bool:
        """One datagram of ``KEY=VALUE`` lines (keys upper-case; newlines in values become spaces)."""
        if self.address is None:
            return False
        text = "\n".join(f"{k.upper()}={str(v).replace(chr(10), ' ')}" for k, v in fields.items())
        with self._lock:
            try:
                if self._sock is None:
                    self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.sendto(text.encode(), self.address)
                return True
            except OSError as exc:
                if not self._failed:  # e.g. systemd gone; the service goes on
                    self._failed = True
                    log_event(logger, logging.WARNING, "systemd", "cannot notify systemd", error=str(exc))
                return False

    def ready(self, status: str) -> bool:
        return self.send(ready=1, status=status)

    def status(self, status: str) -> bool:
        return self.send(status=status)

    def stopping(self, status: str = "stopping") -> bool:
        return self.send(stopping=1, status=status)

    def close(self) -> None:
        with self._lock:
            if self._sock is not None:
                self._sock.close()
                self._sock = None


class Heartbeat:
    """When each worker last showed it was alive; :meth:`silence` is the oldest such age."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._beats: dict[int, float] = {}

    def beat(self) -> None:
        with self._lock:
            self._beats[threading.get_ident()] = time.monotonic()

    def silence(self) -> float:
        """Seconds since the least recent worker last beat (0 before any beat)."""
        with self._lock:
            oldest = min(self._beats.values(), default=None)
        return 0.0 if oldest is None else time.monotonic() - oldest


class Watchdog:
    """Pings ``WATCHDOG=1`` every half ``interval`` while no worker has been silent longer than half of it
    (at least two heartbeats: :data:`HEARTBEAT_S`)."""

    def __init__(self, notifier: Notifier, heartbeat: Heartbeat, interval: float):
        self.notifier, self.heartbeat, self.interval = notifier, heartbeat, interval
        self.stale_after = max(interval / 2, 2 * HEARTBEAT_S)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="proposald-watchdog", daemon=True)
        self.stuck = False

    def start(self) -> Watchdog:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(1.0)

    def _run(self) -> None:
        while True:
            silence = self.heartbeat.silence()
            stuck = silence > self.stale_after
            if stuck != self.stuck:
                self.stuck = stuck
                if stuck:
                    msg = "a worker is stuck: watchdog pings withheld"
                    log_event(logger, logging.ERROR, "systemd", msg, silent_s=round(silence, 2))
                else:
                    log_event(logger, logging.INFO, "systemd", "workers alive again: watchdog pings resumed")
            if not stuck:
                self.notifier.send(watchdog=1)
            if self._stop.wait(self.interval / 2):
                return

    def describe(self) -> str:
        """A clause for STATUS= while a worker is stuck, else ''."""
        return f"; a worker silent for {self.heartbeat.silence():.1f} s" if self.stuck else ""


class StatusNotifying:
    """A Status publisher that also sends each Status's counters to systemd as ``STATUS=``."""

    def __init__(self, publisher: Any, notifier: Notifier, watchdog: Watchdog | None = None):
        self.publisher, self.notifier, self.watchdog = publisher, notifier, watchdog

    def publish(self, st: Any) -> None:
        try:
            self.publisher.publish(st)
        finally:
            if self.notifier.enabled:
                self.notifier.status(status_text(st) + (self.watchdog.describe() if self.watchdog else ""))

    def close(self) -> None:
        self.publisher.close()


def status_text(st: Any) -> str:
    """``STATUS=`` of a Status: model, counters and the median latency."""
    p50 = st.latency_p50_ms
    lat = f", p50 {p50:.1f} ms" if p50 == p50 else ""  # NaN before the first frame
    return (
        f"{st.model_id}: frames_in={st.frames_in} processed={st.processed} dropped={st.dropped} "
        f"rejected={st.rejected}{lat}"
    )
