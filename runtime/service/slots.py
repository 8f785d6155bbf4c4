"""The service's hand-over between Zenoh's threads and its workers: latest-frame-wins slots, the order
in which answers leave, and counters."""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ...protocol import Frame

MAX_PENDING_SONARS = 16  # distinct sonars with a frame waiting; beyond that new sonars' frames are dropped
LATENCY_WINDOW = 1000  # latency percentiles over the last this many processed frames


@dataclass
class PendingFrame:
    frame: Frame
    key: str
    received_ns: int  # time.monotonic_ns() at receipt
    turn: int | None = field(default=None, kw_only=True)  # set by LatestSlots.take (Turns.enter)


class Turns:
    """Answers of one sonar leave in the order its frames were taken, whichever worker finishes first.

    ``enter`` gives a frame its turn (LatestSlots.take does, under its lock, so turns follow the order
    of taking); ``wait`` blocks until every earlier frame of that sonar has left, or ``give_up()`` is
    true (shutdown abandoned the frames in hand: :meth:`wake`); ``leave`` must follow every ``enter``.
    Memory: one entry per frame in hand, none for a sonar with nothing in hand.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._next = 0
        self._queues: dict[str, deque[int]] = {}

    def enter(self, sonar: str) -> int:
        with self._cond:
            turn, self._next = self._next, self._next + 1
            self._queues.setdefault(sonar, deque()).append(turn)
            return turn

    def wait(self, sonar: str, turn: int, give_up: Callable[[], bool]) -> bool:
        """True once ``turn`` is its sonar's oldest in hand; False if ``give_up()`` became true first."""
        with self._cond:
            self._cond.wait_for(lambda: give_up() or self._queues[sonar][0] == turn)
            return self._queues[sonar][0] == turn and not give_up()

    def leave(self, sonar: str, turn: int) -> None:
        with self._cond:
            q = self._queues[sonar]
            q.remove(turn)
            if not q:
                del self._queues[sonar]
            self._cond.notify_all()

    def wake(self) -> None:
        """Make every ``wait`` look at ``give_up`` again."""
        with self._cond:
            self._cond.notify_all()

    def in_hand(self) -> int:
        with self._cond:
            return sum(len(q) for q in self._queues.values())


class LatestSlots:
    """At most one pending frame per sonar; ``put`` replaces (and reports) an older unprocessed one.

    ``take`` serves sonars in the order their pending frame first arrived, so one fast sonar cannot
    starve the others, and gives the frame its turn in :attr:`turns`: with several workers a sonar's
    next frame can be taken while its previous one is still in hand, and its answer waits for that one.
    """

    def __init__(self, max_sonars: int = MAX_PENDING_SONARS):
        self._cond = threading.Condition()
        self._pending: dict[str, PendingFrame] = {}
        self._max = max_sonars
        self._closed = False
        self.turns = Turns()

    def put(self, sonar: str, item: PendingFrame) -> str | None:
        """Store ``item``; returns None, ``"replaced"`` (an older frame was dropped) or ``"refused"``."""
        with self._cond:
            if self._closed or (sonar not in self._pending and len(self._pending) >= self._max):
                return "refused"
            replaced = sonar in self._pending
            self._pending[sonar] = item  # keeps the sonar's place in the order
            self._cond.notify()
            return "replaced" if replaced else None

    def take(
        self, timeout: float | None = None, on_take: Callable[[PendingFrame], None] | None = None
    ) -> PendingFrame | None:
        """The next pending frame, waiting up to ``timeout``; None on timeout or once closed.
        ``on_take(item)`` runs before the lock is released, so a frame taken is never between the
        slot and its taker when :meth:`close` returns."""
        with self._cond:
            self._cond.wait_for(lambda: self._pending or self._closed, timeout)
            if self._closed or not self._pending:
                return None
            item = self._pending.pop(next(iter(self._pending)))
            item.turn = self.turns.enter(item.frame.sonar_id)
            if on_take is not None:
                on_take(item)
            return item

    @property
    def closed(self) -> bool:
        with self._cond:
            return self._closed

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
