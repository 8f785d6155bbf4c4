"""Parts of ``sonar-proposald``: the latest-frame-wins slots, the Status counters, the demo publisher."""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..protocol import MAX_STRING, FanGeometry, Frame, encode_frame, frame_key
from .service_config import DEMO_SONAR, log_event

logger = logging.getLogger(__name__)

MAX_PENDING_SONARS = 16  # distinct sonars with a frame waiting; beyond that new sonars' frames are dropped
LATENCY_WINDOW = 1000  # latency percentiles over the last this many processed frames


def clip_text(text: str, limit: int = MAX_STRING) -> str:
    """``text`` cut to at most ``limit`` UTF-8 bytes, never inside a character."""
    raw = text.encode("utf-8", "replace")
    return text if len(raw) <= limit else raw[:limit].decode("utf-8", "ignore")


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
    """Counters and the latency window behind Status (thread-safe)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.frames_in = self.processed = self.dropped = self.rejected = 0
        self.last_error = ""
        self.latencies: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self.reject_logged = self.reject_suppressed = 0

    def percentiles(self) -> tuple[float, float, float]:
        with self.lock:
            lat = np.fromiter(self.latencies, np.float64, len(self.latencies))
        if lat.size == 0:
            return (float("nan"),) * 3
        p50, p90, p99 = np.percentile(lat, [50, 90, 99])
        return float(p50), float(p90), float(p99)


def demo_loop(session, prefix: str, rate: float, stop: threading.Event) -> None:
    """``--demo``: publish synthetic frames (8 seeds, cycled) on sonar ``demo`` at ``rate`` Hz until ``stop``."""
    from .synth import synth_frame

    pub = session.declare_publisher(frame_key(DEMO_SONAR, prefix))
    frames = [synth_frame(seed) for seed in range(8)]
    period, seq, t_next = 1.0 / rate, 0, time.monotonic()
    try:
        while not stop.is_set():
            sf = frames[seq % len(frames)]
            geom = FanGeometry(sf.apex_x, sf.apex_y, sf.metres_per_pixel)
            pub.put(encode_frame(Frame(seq, time.time_ns(), DEMO_SONAR, sf.image, geom)))
            seq += 1
            t_next = max(t_next + period, time.monotonic() - period)  # no catch-up burst
            stop.wait(max(0.0, t_next - time.monotonic()))
    except Exception as exc:  # noqa: BLE001 - e.g. the session closed under us
        if not stop.is_set():
            log_event(logger, logging.ERROR, "demo", "demo publisher stopped", error=repr(exc))
