"""Latest-frame-wins slots and the Status counters (runtime/service/slots.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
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
    in_hand = slots.in_hand
    assert (a1.turn, b1.turn, a2.turn) == (0, 1, 2) and in_hand.count() == 3
    left = []

    def answer(item):
        with in_hand.answering(item) as wanted:
            assert wanted
            left.append((item.frame.sonar_id, item.frame.seq))

    late = threading.Thread(target=answer, args=(a2,))  # a's second frame finished first: it waits
    late.start()
    late.join(0.1)
    assert late.is_alive() and left == []
    answer(b1)  # another sonar's frame does not wait for a's
    assert left == [("b", 1)]
    answer(a1)
    late.join(5)
    assert left == [("b", 1), ("a", 1), ("a", 2)] and in_hand.count() == 0
    assert in_hand._queues == {}  # nothing kept for sonars with nothing in hand


def test_abandon_gives_up_the_frames_in_hand_and_wakes_a_waiting_turn():
    import threading

    slots = LatestSlots()
    first, second = _taken(slots, "a", 1), _taken(slots, "a", 2)
    result = []

    def answer(item):
        with slots.in_hand.answering(item) as wanted:
            result.append(wanted)

    waiter = threading.Thread(target=answer, args=(second,))
    waiter.start()
    waiter.join(0.1)
    assert waiter.is_alive()
    assert slots.in_hand.abandon() == 2 and slots.in_hand.abandon() == 0  # each frame given up once
    waiter.join(5)
    answer(first)  # finished after shutdown gave up on it
    assert result == [False, False] and slots.in_hand.count() == 0


def test_abandon_waits_for_an_answer_being_published_and_does_not_count_it():
    import threading

    slots = LatestSlots()
    a, b = _taken(slots, "a", 1), _taken(slots, "b", 1)
    inside, release, given_up = threading.Event(), threading.Event(), []

    def publish(item):
        with slots.in_hand.answering(item) as wanted:
            assert wanted
            inside.set()
            assert release.wait(10)

    publisher = threading.Thread(target=publish, args=(a,))
    publisher.start()
    assert inside.wait(10)
    shutdown = threading.Thread(target=lambda: given_up.append(slots.in_hand.abandon()))
    shutdown.start()
    shutdown.join(0.1)
    assert shutdown.is_alive() and given_up == []  # the final Status must count a's answer
    release.set()
    for t in (publisher, shutdown):
        t.join(5)
    assert given_up == [1]  # b only: a was answered
    with slots.in_hand.answering(b) as wanted:
        assert not wanted
    assert slots.in_hand.count() == 0


def test_take_puts_the_frame_in_hand_before_returning_it():
    slots = LatestSlots()
    item = _taken(slots, "a", 1)
    assert slots.close() == 0 and slots.in_hand.count() == 1  # taken: in hand, not pending
    assert slots.take(0.01) is None and slots.in_hand.count() == 1
    with slots.in_hand.answering(item) as wanted:
        assert wanted
    assert slots.in_hand.count() == 0


def test_a_frame_never_taken_has_no_turn():
    item = PendingFrame(Frame(1, 0, "a", np.zeros((2, 2), np.uint8)), "k", 0)
    with pytest.raises(ValueError, match="never taken"):
        with LatestSlots().in_hand.answering(item):
            pass
