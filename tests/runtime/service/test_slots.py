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
