"""Pairing each ProposalSet with its frame, by sonar and seq, in bounded memory.

Frames wait (at most ``PAIR_FRAMES`` per sonar, the oldest forgotten first) for the ProposalSet of
the same sonar and seq. A ProposalSet that comes before its frame (they travel on different keys,
from different publishers) waits for it, until a newer frame of its sonar comes (frames of one sonar
come in order) or ``PAIR_WAIT_S`` has passed; then it is paired with None (its frame was never
received, or forgotten): the page shows its boxes without the image, and ``unpaired`` counts it. Sonars
are bounded too (``MAX_SONARS``; the one heard from least recently is forgotten). Thread-safe: Zenoh
delivers frames and ProposalSets on its own threads.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass

from ..protocol import Frame, ProposalSet
from .config import MAX_SONARS, PAIR_FRAMES

PAIR_WAIT_S = 1.0  # how long a ProposalSet waits at most for a frame that has not come yet


@dataclass(frozen=True, eq=False)
class Paired:
    """A ProposalSet with its frame (None: not received); ``arrived_ns``: when the set arrived here."""

    proposals: ProposalSet
    frame: Frame | None
    arrived_ns: int

    @property
    def sonar_id(self) -> str:
        return self.proposals.sonar_id

    @property
    def seq(self) -> int:
        return self.proposals.seq


class Pairer:
    """Keeps the recent frames of each sonar and pairs ProposalSets with them."""

    def __init__(self, frames_per_sonar: int = PAIR_FRAMES, max_sonars: int = MAX_SONARS) -> None:
        self._per_sonar, self._max_sonars = frames_per_sonar, max_sonars
        self._frames: OrderedDict[str, OrderedDict[int, Frame]] = OrderedDict()
        self._early: OrderedDict[tuple[str, int], Paired] = OrderedDict()  # sets waiting for their frame
        self._lock = threading.Lock()
        self.frames = 0  #: frames received
        self.proposals = 0  #: ProposalSets received
        self.paired = 0  #: ProposalSets paired with their frame
        self.unpaired = 0  #: ProposalSets whose frame was not there
        self.forgotten = 0  #: frames dropped unanswered (their sonar's store was full)

    def _store(self, sonar: str) -> OrderedDict[int, Frame]:
        store = self._frames.get(sonar)
        if store is None:
            store = self._frames[sonar] = OrderedDict()
            if len(self._frames) > self._max_sonars:
                _, old = self._frames.popitem(last=False)
                self.forgotten += len(old)
        else:
            self._frames.move_to_end(sonar)
        return store

    def add_frame(self, frame: Frame) -> list[Paired]:
        """Keep ``frame``; returns its ProposalSet, now paired, where that came first, after the
        sets of older seqs of its sonar still waiting (their frames will not come: unpaired)."""
        with self._lock:
            self.frames += 1
            out = []
            for key in [k for k in self._early if k[0] == frame.sonar_id and k[1] < frame.seq]:
                self.unpaired += 1
                out.append(self._early.pop(key))
            early = self._early.pop((frame.sonar_id, frame.seq), None)
            if early is not None:
                self.paired += 1
                out.append(Paired(early.proposals, frame, early.arrived_ns))
                return out
            store = self._store(frame.sonar_id)
            store.pop(frame.seq, None)
            store[frame.seq] = frame
            while len(store) > self._per_sonar:
                store.popitem(last=False)
                self.forgotten += 1
        return out

    def add_proposals(self, ps: ProposalSet, arrived_ns: int | None = None) -> list[Paired]:
        """``ps`` paired with its frame, or nothing while it waits for it; plus the sets whose wait
        is over (unpaired), oldest first."""
        arrived = time.time_ns() if arrived_ns is None else arrived_ns
        with self._lock:
            self.proposals += 1
            frame = self._store(ps.sonar_id).pop(ps.seq, None)
            out = self._expire_locked(arrived, keep=len(self._early) >= self._per_sonar * 4)
            if frame is None:
                self._early[(ps.sonar_id, ps.seq)] = Paired(ps, None, arrived)
            else:
                self.paired += 1
                out.append(Paired(ps, frame, arrived))
        return out

    def expire(self, now_ns: int | None = None) -> list[Paired]:
        """The sets that waited ``PAIR_WAIT_S`` for a frame in vain (unpaired), oldest first."""
        with self._lock:
            return self._expire_locked(time.time_ns() if now_ns is None else now_ns)

    def _expire_locked(self, now: int, keep: bool = False) -> list[Paired]:
        out = []
        limit = now - int(PAIR_WAIT_S * 1e9)
        while self._early:
            key, item = next(iter(self._early.items()))
            if item.arrived_ns > limit and not keep:
                break
            keep = False  # full: the oldest goes now, whatever its age
            del self._early[key]
            self.unpaired += 1
            out.append(item)
        return out

    def waiting(self) -> int:
        """Frames held now, all sonars together (bounded by frames_per_sonar * max_sonars)."""
        with self._lock:
            return sum(len(s) for s in self._frames.values()) + len(self._early)

    def counters(self) -> dict[str, int]:
        with self._lock:
            return {
                "frames": self.frames,
                "proposals": self.proposals,
                "paired": self.paired,
                "unpaired": self.unpaired,
                "forgotten": self.forgotten,
            }
