"""The service's hand-over between Zenoh's threads and its workers: latest-frame-wins slots, the frames
in hand (and the order in which their answers leave), and counters."""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from ...protocol import Frame
from ..normalize import StreamTurn

MAX_PENDING_SONARS = 16  # distinct sonars with a frame waiting; beyond that new sonars' frames are dropped
LATENCY_WINDOW = 1000  # latency percentiles over the last this many processed frames


@dataclass
class PendingFrame:
    frame: Frame
    key: str
    received_ns: int  # time.monotonic_ns() at receipt
    turn: int | None = field(default=None, kw_only=True)  # set by LatestSlots.take (InHand.enter)
    # its place in its sonar's intensity stream, taken in the order of taking (LatestSlots' on_take)
    stream_turn: StreamTurn | None = field(default=None, kw_only=True)


class InHand:
    """The frames the workers hold, from taking to answer: the service's one record of them.

    Each frame taken gets a turn (:meth:`enter`, which LatestSlots.take calls under its own lock, so
    turns follow the order of taking and a frame taken is in hand by the time LatestSlots.close
    returns). A sonar's answers leave in the order its frames were taken, whichever worker finishes
    first: :meth:`answering` waits for every earlier frame of that sonar to leave, then brackets the
    answer. :meth:`abandon` (shutdown) gives up on every frame in hand: none is answered from then on.
    Memory: one entry per frame in hand, none for a sonar with nothing in hand.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._next = 0
        self._queues: dict[str, deque[int]] = {}
        self._answering = 0  # frames past the check in answering(), their answer being published
        self.abandoned = False

    def enter(self, sonar: str) -> int:
        """A new frame of ``sonar`` in hand; returns its turn."""
        with self._cond:
            turn, self._next = self._next, self._next + 1
            self._queues.setdefault(sonar, deque()).append(turn)
            return turn

    @contextmanager
    def answering(self, item: PendingFrame) -> Iterator[bool]:
        """Wait for ``item``'s turn, then yield True (answer it now) or False (shutdown abandoned it:
        publish nothing); ``item`` leaves at the end either way. ``item`` must be in hand (taken)."""
        sonar, turn = item.frame.sonar_id, item.turn
        if turn is None:
            raise ValueError(f"frame {sonar}#{item.frame.seq} was never taken: it has no turn")
        with self._cond:
            self._cond.wait_for(lambda: self.abandoned or self._queues[sonar][0] == turn)
            wanted = not self.abandoned
            self._answering += wanted
        try:
            yield wanted
        finally:
            with self._cond:
                self._answering -= wanted
                q = self._queues[sonar]
                q.remove(turn)
                if not q:
                    del self._queues[sonar]
                self._cond.notify_all()

    def abandon(self) -> int:
        """Give up on the frames in hand; returns how many, once an answer being published has left
        (that one is not given up). 0 once abandoned: each frame is given up once."""
        with self._cond:
            if self.abandoned:
                return 0
            self.abandoned = True
            given_up = self.count() - self._answering
            self._cond.notify_all()
            self._cond.wait_for(lambda: self._answering == 0)
            return given_up

    def count(self) -> int:
        """Frames in hand now (taken, not yet left)."""
        with self._cond:
            return sum(len(q) for q in self._queues.values())


class LatestSlots:
    """At most one pending frame per sonar; ``put`` replaces (and reports) an older unprocessed one.

    ``take`` serves sonars in the order their pending frame first arrived, so one fast sonar cannot
    starve the others, and puts the frame in :attr:`in_hand` with its turn: with several workers a
    sonar's next frame can be taken while its previous one is still in hand, and its answer waits for
    that one. ``on_take`` is called with each frame taken, under the same lock (so in the order of
    taking): the service gives the frame its turn in its sonar's intensity stream there.
    """

    def __init__(
        self, max_sonars: int = MAX_PENDING_SONARS, on_take: Callable[[PendingFrame], None] | None = None
    ):
        self._on_take = on_take
        self._cond = threading.Condition()
        self._pending: dict[str, PendingFrame] = {}
        self._max = max_sonars
        self._closed = False
        self.in_hand = InHand()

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
        """The next pending frame, waiting up to ``timeout``; None on timeout or once closed. The frame
        is in hand before the lock is released, so none is between the slot and its taker when
        :meth:`close` returns."""
        with self._cond:
            self._cond.wait_for(lambda: self._pending or self._closed, timeout)
            if self._closed or not self._pending:
                return None
            item = self._pending.pop(next(iter(self._pending)))
            item.turn = self.in_hand.enter(item.frame.sonar_id)
            if self._on_take is not None:
                self._on_take(item)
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
