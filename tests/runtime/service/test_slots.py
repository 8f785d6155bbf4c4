"""Latest-frame-wins slots and the Status counters (runtime/service/slots.py)."""

from __future__ import annotations

import math

import numpy as np
from sonar_proposals.protocol import Frame
from sonar_proposals.runtime.service.slots import LatestSlots, PendingFrame, Stats


def test_latest_slots_replace_and_order():
    slots = LatestSlots(max_sonars=2)
    item = lambda seq: PendingFrame(Frame(seq, 0, "a", np.zeros((2, 2), np.uint8)), "k", 0)  # noqa: E731
    assert slots.put("a", item(1)) is None
    assert slots.put("b", item(2)) is None
    assert slots.put("a", item(3)) == "replaced"  # a's older frame is dropped, a keeps its turn
    assert slots.put("c", item(4)) == "refused"  # bounded: at most 2 sonars pending
    assert slots.take(0).frame.seq == 3 and slots.take(0).frame.seq == 2 and slots.take(0.01) is None
    slots.put("a", item(5))
    assert slots.close() == 1 and slots.take(0) is None and slots.put("a", item(6)) == "refused"


def test_stats_percentiles():
    s = Stats()
    assert all(math.isnan(v) for v in s.percentiles())
    s.latencies.extend([10.0, 20.0, 30.0, 40.0, 50.0])
    # numpy's linear interpolation: rank (n - 1) * q = 4 * q -> 2.0, 3.6, 3.96
    assert s.percentiles() == (30.0, 46.0, 49.6)


def _taken(slots: LatestSlots, sonar: str, seq: int):
    slots.put(sonar, PendingFrame(Frame(seq, 0, sonar, np.zeros((2, 2), np.uint8)), "k", 0))
    return slots.take(0)


def test_turns_follow_the_order_frames_were_taken_per_sonar():
    import threading

    slots = LatestSlots()
    a1, b1, a2 = _taken(slots, "a", 1), _taken(slots, "b", 1), _taken(slots, "a", 2)
    turns = slots.turns
    assert (a1.turn, b1.turn, a2.turn) == (0, 1, 2) and turns.in_hand() == 3
    left = []

    def answer(item):
        assert turns.wait(item.frame.sonar_id, item.turn, lambda: False)
        left.append((item.frame.sonar_id, item.frame.seq))
        turns.leave(item.frame.sonar_id, item.turn)

    late = threading.Thread(target=answer, args=(a2,))  # a's second frame finished first: it waits
    late.start()
    late.join(0.1)
    assert late.is_alive() and left == []
    answer(b1)  # another sonar's frame does not wait for a's
    assert left == [("b", 1)]
    answer(a1)
    late.join(5)
    assert left == [("b", 1), ("a", 1), ("a", 2)] and turns.in_hand() == 0
    assert turns._queues == {}  # nothing kept for sonars with nothing in hand


def test_a_waiting_turn_gives_up_when_woken_by_shutdown():
    import threading

    slots = LatestSlots()
    first, second = _taken(slots, "a", 1), _taken(slots, "a", 2)
    gave_up, result = threading.Event(), []
    waiter = threading.Thread(
        target=lambda: result.append(slots.turns.wait("a", second.turn, gave_up.is_set))
    )
    waiter.start()
    waiter.join(0.1)
    assert waiter.is_alive()
    gave_up.set()
    slots.turns.wake()
    waiter.join(5)
    assert result == [False]
    slots.turns.leave("a", second.turn)
    slots.turns.leave("a", first.turn)
    assert slots.turns.in_hand() == 0


def test_on_take_sees_the_item_before_take_returns_it():
    slots, seen = LatestSlots(), []
    slots.put("a", PendingFrame(Frame(1, 0, "a", np.zeros((2, 2), np.uint8)), "k", 0))
    item = slots.take(0, on_take=lambda it: seen.append((it, slots._cond._is_owned())))
    assert seen == [(item, True)]  # called with the slots' lock held
    assert slots.take(0.01, on_take=seen.append) is None and len(seen) == 1
