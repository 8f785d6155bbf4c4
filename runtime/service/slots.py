"""The service's hand-over between Zenoh's threads and its worker: latest-frame-wins slots, and counters."""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

from ...protocol import Frame

MAX_PENDING_SONARS = 16  # distinct sonars with a frame waiting; beyond that new sonars' frames are dropped
LATENCY_WINDOW = 1000  # latency percentiles over the last this many processed frames


@dataclass
class PendingFrame:
    frame: Frame
    key: str
    received_ns: int  # time.monotonic_ns() at receipt


class LatestSlots:
    """At most one pending frame per sonar; ``put`` replaces (and reports) an older unprocessed one.

    ``take`` serves sonars in the order their pending frame first arrived, so one fast sonar cannot
    starve the others.
    """

    def __init__(self, max_sonars: int = MAX_PENDING_SONARS):
        self._cond = threading.Condition()
        self._pending: dict[str, PendingFrame] = {}
        self._max = max_sonars
        self._closed = False

    def put(self, sonar: str, item: PendingFrame) -> str | None:
        """Store ``item``; returns None, ``"replaced"`` (an older frame was dropped) or ``"refused"``."""
        with self._cond:
            if self._closed or (sonar not in self._pending and len(self._pending) >= self._max):
                return "refused"
            replaced = sonar in self._pending
            self._pending[sonar] = item  # keeps the sonar's place in the order
            self._cond.notify()
            return "replaced" if replaced else None

    def take(self, timeout: float | None = None) -> PendingFrame | None:
        """The next pending frame, waiting up to ``timeout``; None on timeout or once closed."""
        with self._cond:
            self._cond.wait_for(lambda: self._pending or self._closed, timeout)
            if self._closed or not self._pending:
                return None
            return self._pending.pop(next(iter(self._pending)))

    def close(self) -> int:
        """Refuse further frames, wake ``take``; returns the number of pending frames discarded."""
        with self._cond:
            self._closed = True
            n = len(self._pending)
            self._pending.clear()
            self._cond.notify_all()
            return n


class Stats:
    """Counters and the latency window behind Status (thread-safe: hold ``lock`` to change them)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.frames_in = self.processed = self.dropped = self.rejected = 0
        self.skipped = 0  # frames of sonars another live service owns (--share); not in Status
        self.last_error = ""
        self.latencies: deque[float] = deque(maxlen=LATENCY_WINDOW)

    def percentiles(self) -> tuple[float, float, float]:
        with self.lock:
            lat = np.fromiter(self.latencies, np.float64, len(self.latencies))
        if lat.size == 0:
            return (float("nan"),) * 3
        p50, p90, p99 = np.percentile(lat, [50, 90, 99])
        return float(p50), float(p90), float(p99)
